"""The executor's chunker, property-tested over every (B, chunk, width) in a grid: the
chunks are the episodes 0..B-1, each exactly once and in order, none empty, none larger
than asked (a chunker that drops a last chunk of one episode loses it silently)."""

import math
from types import SimpleNamespace

import pytest

from cpjax.episodes.executors import chunks, width


def _check_partition(B: int, got: list[range], size: int) -> None:
    assert [i for r in got for i in r] == list(range(B)), (B, size, got)
    assert all(r.step == 1 and 1 <= len(r) <= size for r in got), (B, size, got)
    # all full but the last, so as few chunks as the size allows
    assert len(got) == math.ceil(B / size), (B, size, got)
    assert all(len(r) == size for r in got[:-1]), (B, size, got)


def test_explicit_chunk_sizes_partition_the_episodes():
    for B in range(1, 41):
        for size in range(1, B + 3):
            for ex in (None, SimpleNamespace(cpjax_width=3)):  # an explicit size wins
                _check_partition(B, chunks(B, size, ex), size)


def test_default_chunks_split_the_episodes_over_the_executors_width():
    # the widths an executor may declare: a Dask executor's cpjax_width, a LocalPool's
    # n, a concurrent.futures pool's _max_workers
    for w in range(1, 10):
        for ex in (
            SimpleNamespace(cpjax_width=w),
            SimpleNamespace(n=w),
            SimpleNamespace(_max_workers=w),
        ):
            assert width(ex) == w
            for B in range(1, 41):
                got = chunks(B, None, ex)
                size = math.ceil(B / w)
                _check_partition(B, got, size)
                assert len(got) <= w  # no more tasks than the executor runs at once
    for B in range(1, 41):  # in-process: one chunk of all B
        assert chunks(B, None, None) == [range(0, B)]


def test_the_chunker_catches_one_episode_left_over():
    """The case of the issue: B = 5 in chunks of 2 ends with a chunk of episode 4."""
    assert chunks(5, 2, None) == [range(0, 2), range(2, 4), range(4, 5)]
    assert chunks(1, 1, None) == [range(0, 1)]
    assert chunks(5, None, SimpleNamespace(cpjax_width=2)) == [range(0, 3), range(3, 5)]


@pytest.mark.parametrize("size", [0, -2, 1.5])
def test_bad_chunk_sizes_are_refused(size):
    with pytest.raises(ValueError, match="chunk"):
        chunks(5, size, None)
