"""The trajectory container: a batch of multi-agent recordings.

``Trajectories`` is a host-side (numpy) container. It is validated once, when it is made,
and is immutable afterwards: its arrays are read-only and its fields frozen. Kernels take
its arrays (``pos``, ``valid``) as plain arguments; the container itself never enters jit.

Time convention: step ``s`` of a recording is absolute; mission time ``t`` (the paper's
``Y_t``) is the absolute step ``t0 + t``. Steps ``0 .. t0-1`` are history the predictor may
read at mission time 0 (the paper's ``Y_{-20}, ..., Y_{-1}`` of scenario 1).
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import jax

FORMAT_VERSION = 1
_NPZ_KEYS = ("pos", "valid", "dt", "t0", "meta", "format_version")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectories:
    """A batch of K recordings of N agents over S steps.

    Attributes:
      pos: f32[K, S, N, 2] positions (x, y) in metres. Entries where ``valid`` is False
        carry no meaning (they are stored as 0).
      valid: bool[K, S, N] presence mask; all True when not given.
      dt: sample time in seconds, > 0.
      t0: absolute index of mission step 0 (number of history steps before it).
      meta: free JSON-serialisable metadata (generator config, seed, source...).
    """

    pos: np.ndarray
    valid: np.ndarray
    dt: float
    t0: int = 0
    meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __init__(
        self,
        pos: np.ndarray,
        valid: np.ndarray | None = None,
        dt: float = 1.0,
        t0: int = 0,
        meta: Mapping[str, Any] | None = None,
    ):
        pos = np.asarray(pos)
        if pos.ndim != 4 or pos.shape[-1] != 2:
            raise ValueError(
                f"pos must have shape [K, S, N, 2] (recordings, steps, agents, xy); got shape "
                f"{pos.shape}. Add the missing axes, e.g. pos[None] for a single recording."
            )
        K, S, N, _ = pos.shape
        if K == 0 or S == 0 or N == 0:
            raise ValueError(
                f"empty batch: pos has shape {pos.shape}; need at least one recording, one "
                "step and one agent."
            )
        if valid is None:
            valid = np.ones((K, S, N), dtype=bool)
        else:
            valid = np.asarray(valid)
            if valid.shape != (K, S, N):
                raise ValueError(
                    f"valid mask must have shape [K, S, N] = {(K, S, N)} to match pos "
                    f"{pos.shape}; got {valid.shape}."
                )
            if valid.dtype != bool:
                raise ValueError(f"valid mask must be boolean; got dtype {valid.dtype}.")
        try:
            dt = float(dt)
        except (TypeError, ValueError) as e:
            raise ValueError(f"dt must be a positive number of seconds; got {dt!r}.") from e
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number of seconds; got dt={dt}.")
        if int(t0) != t0 or not 0 <= int(t0) < S:
            raise ValueError(f"t0 must be an integer step index in [0, S={S}); got t0={t0}.")
        pos = pos.astype(np.float32)
        bad = ~np.isfinite(pos).all(axis=-1) & valid
        if bad.any():
            k, s, j = np.argwhere(bad)[0]
            raise ValueError(
                f"pos holds {int(bad.sum())} non-finite (NaN/inf) entries where valid is True; "
                f"the first is recording {k}, step {s}, agent {j}: {pos[k, s, j].tolist()}. "
                "Mark missing samples invalid in the mask instead of storing NaN."
            )
        pos = np.where(valid[..., None], pos, np.float32(0.0))
        meta = dict(meta or {})
        try:
            json.dumps(meta)
        except TypeError as e:
            raise ValueError(f"meta must be JSON-serialisable: {e}") from e
        object.__setattr__(self, "pos", _readonly(pos))
        object.__setattr__(self, "valid", _readonly(valid))
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "t0", int(t0))
        object.__setattr__(self, "meta", MappingProxyType(meta))

    # --- shape helpers -------------------------------------------------------------------
    @property
    def num_recordings(self) -> int:
        return self.pos.shape[0]

    @property
    def num_steps(self) -> int:
        return self.pos.shape[1]

    @property
    def num_agents(self) -> int:
        return self.pos.shape[2]

    @property
    def mission_steps(self) -> int:
        """Steps available after mission step 0: the largest usable τ."""
        return self.num_steps - 1 - self.t0

    def __len__(self) -> int:
        return self.num_recordings

    def __repr__(self) -> str:
        K, S, N, _ = self.pos.shape
        return f"Trajectories(K={K}, S={S}, N={N}, dt={self.dt}, t0={self.t0})"

    def batch_last_arrays(self) -> tuple[jax.Array, jax.Array]:
        """``(pos f32[S, N, 2, K], valid bool[S, N, K])`` as JAX arrays, the recordings on
        the minor axis, where XLA on CPU vectorises best. Transposed and transferred once,
        then cached: the container is immutable, so the copy never goes stale."""
        cached = self.__dict__.get("_batch_last")
        if cached is None:
            import jax.numpy as jnp

            cached = (
                jnp.asarray(np.ascontiguousarray(np.moveaxis(self.pos, 0, -1))),
                jnp.asarray(np.ascontiguousarray(np.moveaxis(self.valid, 0, -1))),
            )
            object.__setattr__(self, "_batch_last", cached)
        return cached

    # --- derived containers --------------------------------------------------------------
    def digest(self) -> str:
        """A short hash of the recordings (pos, valid, dt, t0): cache keys of models
        trained on them, and the data fields of a sweep's rows."""
        from cpjax.io import array_digest

        return array_digest(self.pos, self.valid, extra=repr((float(self.dt), int(self.t0))))

    def subset(self, index: np.ndarray | Sequence[int] | slice) -> Trajectories:
        """The recordings at ``index`` (an index array or a slice), same dt, t0 and meta."""
        return Trajectories(self.pos[index], self.valid[index], self.dt, self.t0, self.meta)

    def with_meta(self, **updates: Any) -> Trajectories:
        return Trajectories(self.pos, self.valid, self.dt, self.t0, {**self.meta, **updates})

    def split(
        self, sizes: Sequence[int] | Sequence[float], *, seed: int
    ) -> tuple[Trajectories, ...]:
        """Disjoint random subsets, e.g. ``train, cal, test = traj.split([2000, 2000, 500],
        seed=0)`` or ``traj.split([0.4, 0.4, 0.2], seed=0)``.

        Integer sizes are counts (their sum must not exceed K). Float sizes are fractions in
        [0, 1] summing to at most 1; counts are floor(f*K), and when the fractions sum to 1
        the remainder goes to the parts with the largest fractional parts, so every
        recording is used. The permutation comes from ``numpy.random.default_rng(seed)``.
        """
        idx = split_indices(self.num_recordings, sizes, seed=seed)
        return tuple(self.subset(i) for i in idx)

    # --- persistence ---------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (no pickle: metadata is stored as strict JSON text).

        The write is atomic (a temporary file in the same folder, fsynced, then renamed
        over ``path``) and byte-reproducible: equal data give equal files."""
        from cpjax.io import atomic_save_npz, dumps_strict

        return atomic_save_npz(
            path,
            pos=self.pos,
            valid=self.valid,
            dt=np.float64(self.dt),
            t0=np.int64(self.t0),
            meta=np.array(dumps_strict(dict(self.meta), indent=None)),
            format_version=np.int64(FORMAT_VERSION),
        )

    @classmethod
    def load(cls, path: str | Path) -> Trajectories:
        """Read a file written by :meth:`save`; never unpickles."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no trajectory file at {path}")
        try:
            z = np.load(path, allow_pickle=False)
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
            raise ValueError(f"{path} is not a readable .npz file ({e}); regenerate it.") from e
        with z:
            missing = [k for k in _NPZ_KEYS if k not in z.files]
            if missing:
                raise ValueError(
                    f"{path} is not a cpjax trajectory file: missing {missing} "
                    f"(it has {sorted(z.files)}). Write it with Trajectories.save."
                )
            try:
                data = {k: z[k] for k in _NPZ_KEYS}
            except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
                raise ValueError(f"{path}: a field cannot be read safely ({e}).") from e
            version = int(data["format_version"])
            if version > FORMAT_VERSION:
                raise ValueError(
                    f"{path} has format version {version}, newer than this cpjax reads "
                    f"({FORMAT_VERSION}); upgrade cpjax."
                )
        try:
            meta = json.loads(str(data["meta"]))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: metadata is not valid JSON ({e}).") from e
        return cls(data["pos"], data["valid"], float(data["dt"]), int(data["t0"]), meta)


def split_indices(n: int, sizes: Sequence[int] | Sequence[float], *, seed: int) -> list[np.ndarray]:
    """Index arrays of disjoint random subsets of ``range(n)``; see ``Trajectories.split``."""
    sizes = list(sizes)
    if not sizes:
        raise ValueError("sizes must name at least one part, e.g. [2000, 2000, 500].")
    if any(isinstance(s, bool) for s in sizes):
        raise ValueError(f"sizes must be counts or fractions; got {sizes}.")
    if all(isinstance(s, (int, np.integer)) for s in sizes):
        counts = [int(s) for s in sizes]
        if any(c < 0 for c in counts) or sum(counts) > n:
            raise ValueError(
                f"split counts {counts} (sum {sum(counts)}) must be non-negative and sum to "
                f"at most the {n} recordings available."
            )
    else:
        fr = np.asarray(sizes, dtype=float)
        if (fr < 0).any() or (fr > 1).any() or fr.sum() > 1 + 1e-9:
            raise ValueError(
                f"split fractions {sizes} must lie in [0, 1] and sum to at most 1 "
                f"(sum {fr.sum():.6g})."
            )
        raw = fr * n
        whole = np.floor(raw + 1e-9).astype(int)
        if abs(fr.sum() - 1) <= 1e-9:
            rest = n - whole.sum()
            order = np.argsort(-(raw - whole), kind="stable")
            whole[order[:rest]] += 1
        counts = whole.tolist()
    perm = np.random.default_rng(seed).permutation(n)
    out, start = [], 0
    for c in counts:
        out.append(np.sort(perm[start : start + c]))
        start += c
    return out


def subsample(traj: Trajectories, n: int, seed: int) -> Trajectories:
    """``traj`` when it holds at most ``n`` recordings, else a seeded subset of ``n``
    (:func:`split_indices`): the training and validation windows of the ETH/UCY and
    crowds studies."""
    if len(traj) <= n:
        return traj
    return traj.subset(split_indices(len(traj), [n], seed=seed)[0])
