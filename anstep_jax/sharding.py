"""Seeds and variants sharded over devices (``jax.sharding``), and multi-host start-up.

The runner trains ``rows = seeds x variants`` in one vmapped program.  :class:`Placement` lays the
leading (row) axis of every batched array -- PRNG keys, target variants, the whole training state,
the per-row metrics -- over a 1-D :class:`jax.sharding.Mesh` with axis name ``"seed"``
(``NamedSharding(mesh, PartitionSpec("seed"))``); the chunk index stays replicated.  The vmapped
``init``/``run_chunk`` are jitted with those ``out_shardings``, so each device runs
``rows / num_devices`` rows of the same program, compiled once.  Rows never talk to each other, so
XLA inserts no collectives.

Rows that do not divide evenly are padded: the padded rows are copies of the last real row (its key
and variant), trained alongside and dropped from metrics; checkpoints hold the padded state (so a
resume must pad to the same row count, see :meth:`Placement.check_checkpoint_rows`).

With one device (and one process) :func:`placement` returns a placement whose ``mesh`` is None and
whose methods are the identity / plain ``jax.jit``: the single-device path is unchanged.

Multi-host: :func:`initialize_distributed` calls ``jax.distributed.initialize`` when
``ANSTEP_DISTRIBUTED=1`` (one process per host, coordinates from ``JAX_COORDINATOR_ADDRESS``,
``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID`` or their ``ANSTEP_*`` twins; docs/scaling.md).  The mesh
then spans the first ``devices`` local devices of every process; only process 0 writes the run
directory (:attr:`Placement.is_writer`), every process takes part in checkpoint saves (orbax
writes each process's shards; the directory must be on a shared filesystem).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from anstep_jax.config import ConfigError

AXIS = "seed"

_ENV = {
    "coordinator_address": ("ANSTEP_COORDINATOR_ADDRESS", "JAX_COORDINATOR_ADDRESS"),
    "num_processes": ("ANSTEP_NUM_PROCESSES", "JAX_NUM_PROCESSES"),
    "process_id": ("ANSTEP_PROCESS_ID", "JAX_PROCESS_ID"),
    "local_device_ids": ("ANSTEP_LOCAL_DEVICE_IDS", "JAX_LOCAL_DEVICE_IDS"),
}


def _env(name: str) -> str | None:
    for var in _ENV[name]:
        value = os.environ.get(var)
        if value not in (None, ""):
            return value
    return None


def initialize_distributed(force: bool = False) -> bool:
    """Start ``jax.distributed`` if asked (``ANSTEP_DISTRIBUTED=1`` or ``force``); True if it runs.

    Must run before any JAX computation in the process (the runner calls it first thing).
    Arguments come from ``ANSTEP_COORDINATOR_ADDRESS`` / ``JAX_COORDINATOR_ADDRESS``
    (``host:port`` of process 0), ``*_NUM_PROCESSES``, ``*_PROCESS_ID`` and optionally
    ``*_LOCAL_DEVICE_IDS`` (comma-separated); whatever is unset is left to JAX's own cluster
    auto-detection (SLURM, Open MPI, TPU pods, ...).  Idempotent.
    """
    if not (force or os.environ.get("ANSTEP_DISTRIBUTED", "") not in ("", "0", "false", "False")):
        return False
    if jax.distributed.is_initialized():
        return True
    kw: dict[str, Any] = {}
    if (addr := _env("coordinator_address")) is not None:
        kw["coordinator_address"] = addr
    for name in ("num_processes", "process_id"):
        if (value := _env(name)) is not None:
            try:
                kw[name] = int(value)
            except ValueError:
                raise ConfigError(f"{_ENV[name][1]} must be an integer, got {value!r}") from None
    if (ids := _env("local_device_ids")) is not None:
        kw["local_device_ids"] = [int(i) for i in ids.split(",") if i.strip()]
    jax.distributed.initialize(**kw)
    return True


def is_writer() -> bool:
    """Process 0 writes the run directory (config, metrics, summary, plots, TensorBoard)."""
    return jax.process_index() == 0


@dataclass(frozen=True)
class Placement:
    """Where the rows of the seed x variant batch live.  ``mesh`` is None on the one-device path."""

    mesh: Any  # jax.sharding.Mesh | None
    rows: int  # real rows
    padded_rows: int  # rows in the program (a multiple of the mesh size)

    @property
    def num_devices(self) -> int:
        return 1 if self.mesh is None else int(self.mesh.devices.size)

    @property
    def is_writer(self) -> bool:
        return is_writer()

    @property
    def row_sharding(self):
        from jax.sharding import NamedSharding, PartitionSpec

        return None if self.mesh is None else NamedSharding(self.mesh, PartitionSpec(AXIS))

    @property
    def replicated(self):
        from jax.sharding import NamedSharding, PartitionSpec

        return None if self.mesh is None else NamedSharding(self.mesh, PartitionSpec())

    def describe(self) -> str:
        if self.mesh is None:
            return "1 device"
        pad = f", {self.padded_rows - self.rows} padded" if self.padded_rows != self.rows else ""
        hosts = f" on {jax.process_count()} processes" if jax.process_count() > 1 else ""
        return (f"{self.num_devices} devices{hosts} (mesh axis '{AXIS}'), "
                f"{self.padded_rows // self.num_devices} rows each ({self.rows} rows{pad})")

    # ---------------------------------------------------------------------------- rows in
    def pad(self, tree):
        """Append copies of the last row until ``padded_rows`` (host numpy arrays)."""
        extra = self.padded_rows - self.rows

        def f(x):
            x = np.asarray(x)
            return x if extra == 0 else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])

        return jax.tree.map(f, tree)

    def put_rows(self, tree):
        """Pad ``tree`` (leading axis = rows, the same values on every process) and shard it."""
        if self.mesh is None:
            return tree
        sharding = self.row_sharding

        def put(x):
            x = np.asarray(x)
            return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

        return jax.tree.map(put, self.pad(tree))

    def jit(self, fn, **kw):
        """``jax.jit`` whose outputs (all batched over rows) are laid out over the mesh."""
        if self.mesh is None:
            return jax.jit(fn, **kw)
        return jax.jit(fn, out_shardings=self.row_sharding, **kw)

    def abstract(self, abstract_state):
        """Abstract state (``jax.eval_shape``) carrying the shardings to restore a checkpoint into."""
        sharding = (jax.sharding.SingleDeviceSharding(jax.devices()[0]) if self.mesh is None
                    else self.row_sharding)
        return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding),
                            abstract_state)

    # ---------------------------------------------------------------------------- rows out
    def gather(self, tree):
        """Host numpy copy of the real rows of a batched pytree (all processes get all rows)."""
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            tree = multihost_utils.process_allgather(tree, tiled=True)
        else:
            tree = jax.device_get(tree)
        if self.padded_rows == self.rows:
            return tree
        return jax.tree.map(lambda x: np.asarray(x)[: self.rows], tree)

    def check_checkpoint_rows(self, run_dir, step: int) -> None:
        """Raise ConfigError if checkpoint ``step`` holds a different (padded) row count."""
        saved = checkpoint_rows(run_dir, step)
        if saved is not None and saved != self.padded_rows:
            raise ConfigError(
                f"--resume: checkpoints/{step} in {run_dir} holds {saved} rows but this run "
                f"lays out {self.padded_rows} ({self.rows} real rows over {self.num_devices} devices); "
                f"pick a --devices whose padding gives {saved} rows"
            )


def checkpoint_rows(run_dir, step: int) -> int | None:
    """The (padded) row count checkpoint ``step`` was saved with; None if its metadata is unreadable."""
    meta = checkpoint_metadata(run_dir, step)
    shapes = [tuple(m.shape) for m in jax.tree.leaves(meta) if getattr(m, "shape", None)] if meta else []
    return int(shapes[0][0]) if shapes else None


def checkpoint_metadata(run_dir, step: int):
    """The array metadata tree (shape, dtype, saved sharding) of checkpoint ``step``; None if unreadable."""
    from pathlib import Path

    import orbax.checkpoint as ocp

    try:
        md = ocp.StandardCheckpointer().metadata((Path(run_dir) / "checkpoints" / str(step) / "default").absolute())
    except Exception:  # noqa: BLE001 - metadata is a convenience; restore checks shapes too
        return None
    return getattr(md, "item_metadata", md)


def abstract_from_metadata(meta, sharding=None):
    """Abstract target for restoring a checkpoint onto the current devices (default: device 0),
    whatever mesh it was saved from."""
    sharding = sharding or jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda m: jax.ShapeDtypeStruct(tuple(m.shape), m.dtype, sharding=sharding), meta)


def _mesh_devices(per_process: int) -> list:
    """The first ``per_process`` local devices of every process, process by process."""
    out = []
    for p in range(jax.process_count()):
        local = sorted((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)
        out.extend(local[:per_process])
    return out


def placement(devices: int, rows: int) -> Placement:
    """Choose the mesh for ``rows`` batch rows; ``devices`` = local devices per process (0: auto).

    Auto uses all local devices on a multi-process run; on one process it uses the fewest devices
    that reach the least rows per device (``ceil(rows / local)``), so 6 rows on 4 devices use 3
    (2 each, no padding) and 1 row uses 1 device (the unsharded path).  An explicit ``devices``
    is used as given, padding rows to a multiple of the mesh size.  Raises ConfigError for more
    devices than there are.
    """
    local = jax.local_device_count()
    nproc = jax.process_count()
    if devices < 0:
        raise ConfigError(f"--devices must be >= 0 (0: all local devices), got {devices}")
    if devices > local:
        raise ConfigError(f"--devices {devices}: only {local} local {jax.default_backend()} "
                          f"device{'s' if local != 1 else ''} available")
    if devices == 0:
        if nproc > 1:
            devices = local
        else:
            per = math.ceil(rows / local)
            devices = math.ceil(rows / per)
    total = devices * nproc
    if total == 1:
        return Placement(mesh=None, rows=rows, padded_rows=rows)
    mesh = jax.sharding.Mesh(np.asarray(_mesh_devices(devices)), (AXIS,))
    padded = math.ceil(rows / total) * total
    return Placement(mesh=mesh, rows=rows, padded_rows=padded)
