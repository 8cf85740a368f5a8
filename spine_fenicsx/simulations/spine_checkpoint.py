"""Checkpoint of the mixed (u, p) state, independent of the MPI partition.

``dolfinx.io``'s XDMF cannot read functions back, so the state is written as one ``.npz`` by rank
0: every owned dof of W is keyed by (field, component, reference coordinates of its node) and the
keys are matched on reading. A checkpoint written on N ranks can so be read on M ranks; a
different mesh (hash, or any unmatched key) is refused with a clear message. The file is written
to a temporary name and renamed, so an interrupted run leaves the last complete checkpoint.
Units: mm, MPa, s.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spine_fenicsx import _compat  # noqa: F401

# isort: split

from mpi4py import MPI  # noqa: E402

from spine_fenicsx.config import ConfigError  # noqa: E402
from spine_fenicsx.poro import PoroModel  # noqa: E402

FILE = "checkpoint.npz"
#: Coordinates are rounded to this many decimals (mm) in the keys.
DECIMALS = 6


class CheckpointError(ConfigError):
    """A checkpoint is missing, unreadable or does not match the mesh."""


@dataclass
class Checkpoint:
    """What a checkpoint restored."""

    t: float
    step: int
    dt: float
    path: Path


def _keys_and_indices(model: PoroModel) -> tuple[np.ndarray, np.ndarray]:
    """(n, 5) keys [field, component, x, y, z] and W-local indices of the owned dofs."""
    keys, idx = [], []
    V, V_to_W = model.V, np.asarray(model.V_to_W).reshape(-1)
    n_v = V.dofmap.index_map.size_local
    bs = V.dofmap.index_map_bs
    xv = V.tabulate_dof_coordinates()[:n_v]
    for c in range(bs):
        k = np.column_stack([np.zeros(n_v), np.full(n_v, c), xv])
        keys.append(k)
        idx.append(V_to_W[np.arange(n_v) * bs + c])
    Q, Q_to_W = model.Q, np.asarray(model.Q_to_W).reshape(-1)
    n_q = Q.dofmap.index_map.size_local
    xq = Q.tabulate_dof_coordinates()[:n_q]
    keys.append(np.column_stack([np.ones(n_q), np.zeros(n_q), xq]))
    idx.append(Q_to_W[:n_q])
    K = np.concatenate(keys)
    K[:, 2:] = np.round(K[:, 2:], DECIMALS)
    return K, np.concatenate(idx).astype(np.int64)


def _void(K: np.ndarray) -> np.ndarray:
    K = np.ascontiguousarray(K + 0.0)  # +0.0: no negative zeros in the bytes
    return K.view(np.dtype((np.void, K.dtype.itemsize * K.shape[1]))).ravel()


def write(
    folder: str | Path,
    model: PoroModel,
    t: float,
    step: int,
    mesh_hash: str,
    comm: MPI.Comm,
    dt: float = 0.0,
) -> Path:
    """Write the current state to ``folder/checkpoint.npz`` (collective)."""
    K, idx = _keys_and_indices(model)
    vals = model.w.x.array[idx]
    allK = comm.gather(K, root=0)
    allv = comm.gather(vals, root=0)
    path = Path(folder) / FILE
    if comm.rank == 0:
        assert allK is not None and allv is not None
        tmp = Path(folder) / f".{FILE}.tmp.npz"
        np.savez(
            tmp,
            keys=np.concatenate(allK),
            values=np.concatenate(allv),
            t=t,
            step=step,
            dt=dt,
            mesh_hash=mesh_hash,
        )
        os.replace(tmp, path)
    comm.Barrier()
    return path


def require(folder: str | Path, comm: MPI.Comm) -> Path:
    """The checkpoint file of a run folder, or a CheckpointError naming what is missing."""
    path = Path(folder) / FILE
    ok = comm.bcast(path.is_file() if comm.rank == 0 else None, root=0)
    if not ok:
        raise CheckpointError(
            f"protocol.restart_from = {str(folder)!r}: no checkpoint {str(path)!r} (run the "
            "simulation that writes it first, e.g. night-rest, with output.checkpoint = true)"
        )
    return path


def _load(path: Path, comm: MPI.Comm) -> dict:
    """Every array of a checkpoint file, read by rank 0 and broadcast; CheckpointError if bad."""
    data: dict | str | None = None
    if comm.rank == 0:
        try:
            with np.load(path) as z:
                data = {k: z[k] for k in z.files}
        except Exception as e:  # noqa: BLE001 - zipfile.BadZipFile, EOFError, OSError, ValueError...
            data = (f"checkpoint {str(path)!r} is unreadable ({type(e).__name__}: {e}): it is "
                    "truncated or corrupt; start the run again (--overwrite moves the folder "
                    "aside)")
    # Rank 0 read alone: every rank gets the data or the error, so none waits for another.
    data = comm.bcast(data, root=0)
    if isinstance(data, str):
        raise CheckpointError(data)
    assert data is not None
    missing = sorted({"mesh_hash", "keys", "values", "t", "step", "dt"} - set(data))
    if missing:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is incomplete: it has no {', '.join(missing)} (it was not "
            "written by spine_fenicsx, or the write was cut off); start the run again without "
            "--resume"
        )
    return data


def check(folder: str | Path, comm: MPI.Comm) -> None:
    """Fail early (before meshing, collectively) if a folder's checkpoint is missing or bad."""
    _load(require(folder, comm), comm)


def read(folder: str | Path, model: PoroModel, mesh_hash: str, comm: MPI.Comm) -> Checkpoint:
    """Restore ``model.w`` and ``model.w_n`` from a checkpoint (collective).

    Raises:
        CheckpointError: missing file, a different mesh, or unmatched dofs.
    """
    path = require(folder, comm)
    data = _load(path, comm)
    if str(data["mesh_hash"]) != mesh_hash:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was written on a different mesh (hash "
            f"{data['mesh_hash']} != {mesh_hash}); use the same mesh level and geometry"
        )
    K, idx = _keys_and_indices(model)
    saved = _void(data["keys"])
    order = np.argsort(saved)
    mine = _void(K)
    pos = np.searchsorted(saved[order], mine)
    pos = np.minimum(pos, len(saved) - 1)
    found = saved[order][pos] == mine
    nbad = comm.allreduce(int(np.count_nonzero(~found)))
    if nbad or comm.allreduce(len(mine)) != len(saved):
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not match this mesh ({nbad} dofs not found)"
        )
    model.w.x.array[idx] = data["values"][order[pos]]
    model.w.x.scatter_forward()
    model.commit()
    return Checkpoint(float(data["t"]), int(data["step"]), float(data["dt"]), path)
