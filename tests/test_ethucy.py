"""The ETH/UCY loader against the data README, causality of windows, masks, bad files."""

import os
from pathlib import Path

import numpy as np
import pytest

from cpjax.data.ethucy import load_benchmark, read_scene, scene_grid, windows

ROOT = Path(
    os.environ.get("CPJAX_ETHUCY", Path(__file__).resolve().parents[2] / "shared/data/ethucy")
)
needs_data = pytest.mark.skipif(not ROOT.exists(), reason=f"ETH/UCY data not found at {ROOT}")

# rows and pedestrians per scene, from the data README's statistics table
README = {
    "biwi_eth": (5492, 360),
    "biwi_hotel": (6543, 389),
    "crowds_zara01": (5153, 148),
    "crowds_zara02": (9722, 204),
    "crowds_zara03": (5005, 137),
    "students001": (21813, 415),
    "students003": (17953, 434),
    "uni_examples": (2747, 118),
}


@needs_data
@pytest.mark.parametrize("scene", sorted(README))
def test_rows_and_pedestrians_match_the_readme(scene):
    s = read_scene(ROOT / "scenes" / f"{scene}.txt")
    assert (s.num_rows, len(s.pedestrians)) == README[scene]


@needs_data
def test_observed_part_holds_only_frames_before_the_split_and_masks_match_presence():
    scene = read_scene(ROOT / "scenes" / "crowds_zara01.txt")
    g = scene_grid(scene)
    pos, valid, info = windows(g, obs=8, pred=12, num_agents=4, stride=5)
    assert len(pos) > 100
    rows = scene.rows
    for w in range(0, len(pos), 37):
        split = info[w]["split_frame"]
        start = info[w]["start_frame"]
        for j, pid in enumerate(info[w]["ped_ids"]):
            tr = rows[rows[:, 1] == pid]
            for s in range(20):
                frame = start + 10 * s
                hit = tr[np.isclose(tr[:, 0], frame)]
                assert valid[w, s, j] == (len(hit) == 1)  # mask == presence in the file
                if len(hit):
                    np.testing.assert_allclose(pos[w, s, j], hit[0, 2:], atol=1e-5)
                if s < 8:
                    assert frame <= split  # the observed part is before the split
        # the focal pedestrian is present throughout; neighbours were picked at the split
        assert valid[w, :, 0].all()
        assert all(valid[w, 7, j] for j in range(len(info[w]["ped_ids"])))


@needs_data
def test_load_benchmark_makes_the_pipeline_container():
    tr = load_benchmark(ROOT, "zara1", "test", num_agents=3, stride=4)
    assert tr.pos.shape[1:] == (20, 3, 2) and tr.t0 == 7 and tr.dt == 0.4
    assert tr.meta["benchmark"] == "zara1" and tr.meta["files"][0]["file"].endswith(
        "crowds_zara01.txt"
    )
    with pytest.raises(ValueError, match="unknown benchmark"):
        load_benchmark(ROOT, "mars")


def test_resampling_recovers_a_linear_walk(tmp_path):
    f = tmp_path / "walk.txt"
    lines = [f"{10 * k}\t1.0\t{0.5 * k}\t{1.0 - 0.2 * k}" for k in range(10)]
    f.write_text("\n".join(lines) + "\n")
    g = scene_grid(read_scene(f), dt=0.1)  # 4x finer than the data
    t = (g.frame - g.frame[0]) / 10.0  # in original steps
    np.testing.assert_allclose(g.pos[:, 0, 0], 0.5 * t, atol=1e-9)
    np.testing.assert_allclose(g.pos[:, 0, 1], 1.0 - 0.2 * t, atol=1e-9)
    assert g.present.all() and len(g.frame) == 37


@pytest.mark.parametrize(
    "text, match",
    [
        ("0\t1\t2.0\t3.0\n10\t1\t2.0\n", r"bad\.txt:2: expected 4 columns"),
        ("0\t1\t2.0\t3.0\n10\t1\tx\t3.0\n", r"bad\.txt:2: non-numeric"),
        ("0\t1\tnan\t3.0\n", r"bad\.txt:1: NaN"),
        ("0\t1\t1\t1\n30\t1\t1\t1\n", "gap or an irregular step"),
    ],
)
def test_malformed_file_names_file_and_line(tmp_path, text, match):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        scene_grid(read_scene(f))
