"""The study report (cpjax.report): a tiny study's page in headless Chromium (no console
or network errors, the expected table cells and images), its per-episode records, the
figures' geometry (closest approach, the intersection's layout), and the committed
reports' size, their linked images and their freedom from scripts and the network."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from cpjax.report import record
from cpjax.report.html import write_report
from cpjax.results.schema import read_file

RESULTS = Path(__file__).resolve().parents[1] / "results"
T = 8
GOAL = (-2.0, 0.0)  # 3 m in the mission's 1 s
X0 = (-5.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A scenario-1-shaped results folder from 4 real episodes per controller among
    random walkers (constant-velocity predictions, δ = 0.5): metrics.json, config.toml,
    the snapshot figure, the GIF and the per-episode records with their figures."""
    from cpjax import configfile
    from cpjax.conformal import calibration_scores, table_from_scores
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.episodes.metrics import summarize
    from cpjax.planning.config import MPCConfig
    from cpjax.plots import figures as figs
    from cpjax.predictors import ConstantVelocity
    from cpjax.provenance import provenance, write_json
    from cpjax.results import schema
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    out = tmp_path_factory.mktemp("tiny") / "scenario1_tiny"
    out.mkdir()
    walkers = WalkerConfig(num_agents=3, num_steps=10 + T + 1, t0=10, arena=4.0)
    cal, test = random_walkers(44, 7, walkers).split([40, 4], seed=0)
    pred = ConstantVelocity()
    scores, defined = calibration_scores(pred, cal, T, T)
    table = table_from_scores(np.asarray(scores), 0.5, T, defined=defined)
    preds = Predictions.of(pred, test, T, T)
    mpc = MPCConfig(eps=0.5, slack=True, rho=1e4, max_iter=30, max_iter_warm=5)
    results = {
        m: run_episodes(
            mpc,
            pred,
            table,
            test,
            np.array(X0),
            np.array(GOAL),
            mode=m,
            processes=1,
            predictions=preds,
        )
        for m in ("open", "closed")
    }
    metrics = {m: summarize(r, table) for m, r in results.items()}
    cells = [
        schema.Cell(
            {"controller": m, "planner": "sqp", "policy": table.method},
            schema.controller_label(m),
            metrics[m],
            record.cell_slug({"controller": m}),
        )
        for m in metrics
    ]
    doc = schema.document(
        "scenario1",
        cells,
        regions=[schema.table_region_map(table.to_dict(), "C_{t+κ|t}")],
        summary=["predictor: constant_velocity"],
        paper={"cost_open_loop": 414.0},
        provenance=provenance({"T": T, "delta": 0.5}, 0, 1.0),
    )
    write_json(out / "metrics.json", doc)
    (out / "config.toml").write_text(configfile.dumps(mpc))
    (out / "table.md").write_text("# tiny study\n")
    figs.snapshots(T, GOAL, mpc.r_goal, test, preds, table, results, 0, out / "fig3_snapshots.png")
    figs.animation(
        T, GOAL, mpc.r_goal, test, preds, table, results["closed"], 0, out / "episode.gif"
    )
    scene = figs.Scene(test, preds, table, GOAL, mpc.r_goal)
    for m, r in results.items():
        record.record_cell(out, {"controller": m}, r, table, scene)
    return {
        "out": out,
        "results": results,
        "metrics": metrics,
        "test": test,
        "table": table,
        "scene": scene,
    }


def _check_page(path, **kw):
    from cpjax.report.browser import BrowserMissing, check_page

    try:
        return check_page(path, **kw)
    except BrowserMissing as e:
        pytest.skip(f"headless Chromium unavailable, the browser test is skipped: {e}")


def _srcs(text: str) -> list[str]:
    return re.findall(r'<img src="([^"]*)"', text)


def test_tiny_report_loads_in_chromium_with_its_cells_and_images(tiny, tmp_path):
    out = tmp_path / "study"
    shutil.copytree(tiny["out"], out)
    page = write_report(out)  # the default: beside the images it links
    shot = tmp_path / "report.png"
    seen = _check_page(page, screenshot=shot, width=1200, height=900)
    assert seen.errors == [], seen.errors  # console errors, failed loads, network
    assert seen.broken_images == []  # every linked image found and decoded
    # the study's two figures, and per cell 3 worst-episode snapshots and 1 GIF
    assert len(seen.images) == 2 + 2 * (record.WORST + 1)
    urls = [i["url"] for i in seen.images]
    assert all(u and u.startswith(out.resolve().as_uri() + "/") for u in urls)
    assert sum(u.endswith(".gif") for u in urls) == 3
    # nothing fetched from elsewhere (Chromium lists no file: loads here; a network
    # request would be listed, and refused by the dead proxy)
    assert all(r.startswith(out.resolve().as_uri() + "/") for r in seen.resources)
    assert seen.svgs == 7  # violations, coverage event, per horizon, cost, heat map, 2 timelines
    verdicts = next(t for t in seen.tables if t[0][:2] == ["cell", "verdict"])
    m = tiny["metrics"]
    for row, mode in zip(verdicts[1:], ("open", "closed"), strict=True):
        v = m[mode].violations
        assert row[0] == {"open": "open loop", "closed": "closed loop"}[mode]  # the file's label
        assert row[1] == m[mode].verdict.value
        assert row[2].startswith(f"{v.count}/{v.n} = ")
        assert row[8] == f"{m[mode].goal_reached.count}/4"
    for heading in ("Verdict per cell", "Coverage per horizon", "Worst episodes by margin"):
        assert heading in seen.text
    from PIL import Image

    with Image.open(shot) as im:
        assert im.size == (1200, 900)


def test_page_check_reports_console_errors_and_network_requests(tmp_path):
    page = tmp_path / "bad.html"
    page.write_text(
        '<html><body><script>console.error("boom")</script>'
        '<img src="http://example.invalid/x.png"></body></html>'
    )
    seen = _check_page(page)
    text = " ".join(e["message"] for e in seen.errors)
    assert "boom" in text and "example.invalid" in text
    assert len(seen.broken_images) == 1


def test_report_links_the_folders_images_and_embed_puts_them_inside(tiny, tmp_path):
    out = tmp_path / "study"
    shutil.copytree(tiny["out"], out)
    n_png, n_gif = 1 + 2 * record.WORST, 1 + 2  # the snapshots; the study's GIF and 2 cells'
    text = write_report(out).read_text()
    assert "<script" not in text and '<img src="data:' not in text
    assert not re.search(r'(src|href)="(https?:)?//', text)
    srcs = _srcs(text)
    assert sorted(Path(s).suffix for s in srcs) == [".gif"] * n_gif + [".png"] * n_png
    assert "fig3_snapshots.png" in srcs  # relative to the page, inside the folder
    assert sum(s.startswith(f"{record.RECORDS_DIR}/") for s in srcs) == 2 * (record.WORST + 1)
    for s in srcs:  # every link is a file of the folder
        assert not Path(s).is_absolute() and (out / s).resolve().is_relative_to(out.resolve())
        assert (out / s).stat().st_size > 0
    assert 'href="#cell-' in text  # the verdict table links to the cells' worst episodes
    # a page written elsewhere links back into the folder, relative to where it is
    away = write_report(out, tmp_path / "pages" / "r.html").read_text()
    assert all((tmp_path / "pages" / s).is_file() for s in _srcs(away))
    assert all(s.startswith("../study/") for s in _srcs(away))
    # embed: one self-contained file, every image a data URI
    page = write_report(out, tmp_path / "one.html", embed=True)
    one = page.read_text()
    assert "<script" not in one and not re.search(r'(src|href)="(https?:)?//', one)
    assert one.count('<img src="data:image/png;base64,') == n_png
    assert one.count('<img src="data:image/gif;base64,') == n_gif
    assert len(_srcs(one)) == n_png + n_gif
    assert page.stat().st_size > 2 * len(text)  # the images are inside


def test_each_verdict_has_its_badge_and_colour_and_an_unknown_one_still_renders(tiny, tmp_path):
    """A CERTIFIED cell gets its own badge and chart colour, the legend names the four
    verdicts, and a verdict this version does not know renders grey instead of failing."""
    from cpjax.episodes.safety import Verdict
    from cpjax.plots.charts import UNKNOWN_COLOUR, VERDICT_COLOURS
    from cpjax.provenance import write_json

    out = tmp_path / "study"
    shutil.copytree(tiny["out"], out)
    doc = json.loads((out / "metrics.json").read_text())
    for cell, value in zip(doc["cells"], ("CERTIFIED", "UNHEARD_OF"), strict=True):
        cell["metrics"]["verdict"]["value"] = value  # the open loop's, the closed loop's
        del cell["metrics"]["verdict_line"]  # derived from the verdict: may be left out
    write_json(out / "metrics.json", doc)
    text = write_report(out, tmp_path / "r.html").read_text()
    table = re.search(r'<table id="verdict-table">.*?</table>', text, re.S).group(0)
    assert '<span class="v v-CERTIFIED">CERTIFIED</span>' in table
    assert '<span class="v v-UNHEARD_OF">UNHEARD_OF</span>' in table
    assert "HELD" not in table and "NOT_ESTABLISHED" not in table
    assert set(VERDICT_COLOURS) == {v.value for v in Verdict}
    for v in Verdict:
        assert f".v-{v.value}{{" in text  # a style per verdict
        assert f'<li><span class="v v-{v.value}">{v.value}</span> ' in text  # the legend
    # the charts colour the CERTIFIED cell blue and the unknown one grey
    assert VERDICT_COLOURS["CERTIFIED"] in text and UNKNOWN_COLOUR in text
    # the header counts them, strongest first, the unknown one last
    assert (
        '2 cells: 1 <span class="v v-CERTIFIED">CERTIFIED</span>, '
        '1 <span class="v v-UNHEARD_OF">UNHEARD_OF</span>'
    ) in text


def test_an_episode_gif_has_a_frame_per_step_or_every_kth_step(tiny, tmp_path):
    from PIL import Image

    from cpjax.plots.figures import episode_animation

    with Image.open(tiny["out"] / "episode.gif") as im:  # T = 8: steps 0..8
        assert im.n_frames == T + 1 and im.info["duration"] == 250  # 4 frames per second
    gif = episode_animation(tiny["scene"], tiny["results"]["open"], 1, tmp_path / "e.gif",
                            max_frames=4)  # fmt: skip
    with Image.open(gif) as im:  # every 3rd step: 0, 3, 6
        assert im.n_frames == 3


def test_records_hold_every_episode_and_the_worst_by_margin(tiny):
    recs = record.read_records(tiny["out"])
    assert len(recs) == 2
    for mode, r in tiny["results"].items():
        rec = recs[record.label_json({"controller": mode})]
        np.testing.assert_allclose(rec["margin"], r.margin_cont.min(axis=1), rtol=1e-6)
        np.testing.assert_allclose(rec["cost"], r.cost, rtol=1e-6)
        assert (rec["violated"] == r.violated).all() and (rec["fallback"] == r.failed).all()
        order = np.argsort(r.margin_cont.min(axis=1), kind="stable")[: record.WORST]
        assert rec["worst"].tolist() == order.tolist()
        np.testing.assert_allclose(rec["worst_margin"], r.margin_cont[order], rtol=1e-6)
        for f in rec["figures"]:
            assert (rec["folder"] / f["png"]).stat().st_size > 0


def test_a_cell_recorded_again_leaves_no_drawings_of_the_earlier_run(tiny, tmp_path):
    out = tmp_path / "again"
    shutil.copytree(tiny["out"], out)
    folder = out / record.RECORDS_DIR
    closed, opened = (
        record.cell_slug({"controller": "closed"}),
        record.cell_slug({"controller": "open"}),
    )
    (folder / f"{closed}_e999.png").write_bytes(b"stale")  # an earlier run's worst episode
    (folder / f"{closed}_e998.gif").write_bytes(b"stale")
    before_open = sorted(p.name for p in folder.glob(f"{opened}_e*"))
    assert before_open  # the other cell has drawings, and keeps them
    r = tiny["results"]["closed"]
    record.record_cell(out, {"controller": "closed"}, r, tiny["table"], None)  # numbers only
    assert not list(folder.glob(f"{closed}_e*"))  # stale and earlier drawings gone
    assert sorted(p.name for p in folder.glob(f"{opened}_e*")) == before_open


def test_report_without_records_lists_the_closest_approach_per_cell(tiny, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(tiny["out"], bare, ignore=shutil.ignore_patterns(record.RECORDS_DIR))
    text = write_report(bare).read_text()
    assert "saved no per-episode records" in text and 'href="#cell-' not in text
    mm = tiny["metrics"]["closed"].min_margin.continuous
    assert f"{mm:+.3f}" in text


def test_cell_slugs_are_file_names_and_distinct():
    labels = [
        {"level": "speed ×1.0 (exchangeable)", "controller": "closed"},
        {"level": "speed ×1.0 (exchangeable)", "controller": "closed_no_regions"},
        {"mode": "closed", "delta": 0.05, "H": 20},
        {"mode": "closed", "delta": 0.05, "H": 2},
    ]
    slugs = [record.cell_slug(lb) for lb in labels]
    assert len(set(slugs)) == len(slugs)
    assert all(re.fullmatch(r"[A-Za-z0-9._-]+", s) for s in slugs)
    assert record.worst_episodes(np.array([0.3, np.inf, -0.1, 0.3]), 5).tolist() == [2, 0, 3]


def test_closest_approach_is_where_the_continuous_margin_is_smallest(rng):
    from cpjax.episodes.safety import continuous_margin
    from cpjax.plots.figures import DENSE, closest_approach

    for _ in range(20):
        x = np.cumsum(rng.normal(0, 0.4, (T + 1, 4)), axis=0)
        agents = np.cumsum(rng.normal(0, 0.4, (T + 1, 3, 2)), axis=0)
        valid = rng.random((T + 1, 3)) > 0.2
        mc = continuous_margin(x[None, :, :2], agents[None], valid[None], 0.5)[0]
        c = closest_approach(x, agents, valid, mc, 0.5)
        if not np.isfinite(mc).any():
            assert c is None
            continue
        i = int(np.argmin(mc))  # the interval [i, i + 1] of the smallest margin
        assert i <= c.step <= i + 1
        # the grid finds the minimum to within the motion over 1/(DENSE - 1) of a step
        speed = np.abs(np.diff(x[:, :2], axis=0)).sum() + np.abs(np.diff(agents, axis=0)).sum()
        assert mc.min() - 1e-9 <= c.margin <= mc.min() + speed / (DENSE - 1)
        assert c.distance == pytest.approx(np.linalg.norm(c.robot - c.other))


def test_intersection_layout_is_the_walkable_areas_and_the_roads():
    from cpjax.sim.intersection import IntersectionConfig

    cfg = IntersectionConfig()
    lay = cfg.layout()
    walk = np.concatenate([lay["sidewalk"], lay["crosswalk"]])
    assert sorted(map(tuple, walk)) == sorted(map(tuple, cfg.areas()))
    w = cfg.road_half_width
    for x0, x1, y0, y1 in lay["crosswalk"]:  # every crosswalk spans a road's width
        assert (x0, x1) == (-w, w) or (y0, y1) == (-w, w)
    assert np.abs(cfg.layout(reach=45.0)["road"]).max() == 45.0


def test_cli_writes_the_report_and_reproduce_and_sweep_take_no_report(tiny, tmp_path):
    from cpjax.cli import build_parser, main

    out = tmp_path / "page.html"
    assert main(["report", str(tiny["out"]), "--out", str(out)]) == 0
    assert out.stat().st_size > 0 and '<img src="data:' not in out.read_text()
    assert main(["report", str(tiny["out"]), "--out", str(out), "--embed"]) == 0
    assert "data:image/gif;base64," in out.read_text()
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert not (tmp_path / "missing").exists()
    p = build_parser()
    assert p.parse_args(["reproduce", "scenario1"]).report is True
    assert p.parse_args(["reproduce", "scenario1", "--no-report"]).report is False
    assert p.parse_args(["sweep", "--no-report"]).report is False


COMMITTED = sorted(p.parent.name for p in RESULTS.glob("*/report.html"))


def test_the_committed_reports_are_found():
    assert {"scenario1", "sweeps", "shift", "scenario2", "crowds"} <= set(COMMITTED)


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_reports_are_small_and_link_their_folders_images(name):
    page = RESULTS / name / "report.html"
    # linked, not embedded: the inline SVG charts are most of it (the shift page was 4.1 MB
    # with its 65 images inside, 1.2 MB without)
    assert page.stat().st_size < 2e6
    text = page.read_text()
    assert "<script" not in text and not re.search(r'(src|href)="(https?:)?//', text)
    assert '<img src="data:' not in text  # (an SVG heat map holds its raster inline)
    for s in _srcs(text):  # each a file of the folder, committed beside the page
        assert (page.parent / s).is_file(), s
        assert (page.parent / s).resolve().is_relative_to(page.parent.resolve()), s
    doc = RESULTS / name / "metrics.json"
    if doc.exists() and read_file(doc).cells:
        cells = read_file(doc).cells
        # in the verdict table itself (the legend below it names every verdict)
        table = re.search(r'<table id="verdict-table">.*?</table>', text, re.S).group(0)
        for c in cells:
            value = c.metrics.verdict.text
            assert f'<span class="v v-{value}">{value}</span>' in table


def test_a_sweep_records_its_cells_through_on_cell_and_its_report_drills_in(tmp_path):
    from cpjax.planning.config import MPCConfig
    from cpjax.plots.figures import Scene
    from cpjax.predictors import ConstantVelocity
    from cpjax.sim.synthetic import WalkerConfig, random_walkers
    from cpjax.studies.cells import run_sweep

    walkers = WalkerConfig(num_agents=2, num_steps=10 + T + 1, t0=10, arena=4.0)
    cal, test = random_walkers(42, 8, walkers).split([40, 2], seed=0)
    out = tmp_path / "sweeps"
    seen = []

    def on_cell(cell, result, table, preds):
        seen.append((cell.delta, cell.H, cell.mode))
        label = {"mode": cell.mode.value, "delta": cell.delta, "H": cell.H}
        scene = Scene(test, preds, table, GOAL, 0.25)
        record.record_cell(out, label, result, table, scene, worst=1, gif=False)

    kw = dict(T=T, deltas=[0.5], horizons=[4], modes=("closed", "open"), progress=False)
    mpc = MPCConfig(eps=0.5, slack=True, rho=1e4, max_iter=15, max_iter_warm=5)
    args = (mpc, ConstantVelocity(), cal, test, np.array(X0), np.array(GOAL))
    run_sweep(*args, out=out / "scenario1_delta_H.jsonl", on_cell=on_cell, processes=1, **kw)
    assert seen == [(0.5, 4, "closed"), (0.5, T, "open")]
    text = write_report(out).read_text()
    for label in ({"mode": "closed", "delta": 0.5, "H": 4}, {"mode": "open", "delta": 0.5, "H": T}):
        assert f'href="#cell-{record.cell_slug(label)}"' in text
    assert "saved no per-episode records" not in text
    # a resumed sweep computes nothing, so it records nothing
    run_sweep(*args, out=out / "scenario1_delta_H.jsonl", on_cell=on_cell, processes=1, **kw)
    assert len(seen) == 2
