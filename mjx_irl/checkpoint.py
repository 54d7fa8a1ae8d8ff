"""Atomic, verified checkpoints of an arbitrary pytree (the TrainState) with orbax-checkpoint.

Layout of a checkpoint directory::

    step_00000006/
      state/          orbax (StandardCheckpointHandler) save of the leaves, named leaf_00000, ...
      meta.json       step, config, and each leaf's key path, shape, dtype and PRNG implementation
      manifest.json   sha256 and size of every other file; written last, so it marks completion
    .tmp-step_00000009-<hex>/   a save in progress (or one killed mid-way): never restored

A save is written into a ``.tmp-`` directory and renamed into place, so a reader sees either nothing
or a whole checkpoint. ``restore_latest`` still checks the manifest, because a checkpoint can be
damaged afterwards (a truncated copy, a full disk, a flipped bit) in ways orbax may not notice;
damaged checkpoints are reported with a warning and the next older one is used.

A checkpoint at step ``n`` holds the state after ``n`` training iterations.

PRNG keys: typed keys (``jax.random.key``) are stored as their ``key_data`` and re-wrapped with the
stored implementation; legacy ``uint32`` keys (``jax.random.PRNGKey``) are plain arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from mjx_irl.cli import UsageError
from mjx_irl.runlog import config_to_json

PathLike = str | os.PathLike

_STEP_PREFIX = "step_"
_TMP_PREFIX = ".tmp-"
_FORMAT_VERSION = 1


class CheckpointError(UsageError):
    """Checkpoints exist but none can be used (all damaged, or they do not fit the current state).

    A usage error (exit status 2): the user must point ``--out`` elsewhere or ``--overwrite``.
    """


class Restored(NamedTuple):
    """A restored checkpoint: ``step`` iterations done, the ``state`` and the saved ``meta`` dict."""

    step: int
    state: Any
    meta: dict[str, Any]


def checkpoint_due(completed_iterations: int, *, every: int, total_iterations: int) -> bool:
    """Whether to save after ``completed_iterations``: every ``every`` iterations and at the end."""
    return completed_iterations > 0 and (completed_iterations % every == 0 or completed_iterations == total_iterations)


def _is_typed_key(leaf: Any) -> bool:
    return jax.dtypes.issubdtype(getattr(leaf, "dtype", None), jax.dtypes.prng_key)


def _describe_leaves(state: Any) -> list[dict[str, Any]]:
    """Key path, stored shape/dtype and (for typed keys) the key dtype of each leaf, in flatten order.

    Works on arrays and on ``jax.ShapeDtypeStruct`` (e.g. from ``jax.eval_shape(init_fn, key)``).
    """
    described = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        if _is_typed_key(leaf):
            data = jax.eval_shape(jax.random.key_data, leaf)
            shape, dtype, key_dtype = data.shape, data.dtype, str(leaf.dtype)
        else:
            shape = np.shape(leaf)
            dtype = leaf.dtype if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
            key_dtype = None
        described.append(
            {"path": jax.tree_util.keystr(path), "shape": list(shape), "dtype": str(jax.numpy.dtype(dtype)),
             "key_dtype": key_dtype}
        )
    return described


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync_directory(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_json(path: Path, data: Any) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())


def _orbax_checkpointer():
    import orbax.checkpoint as ocp  # lazy: heavy import, only needed when saving or restoring

    return ocp, ocp.Checkpointer(ocp.StandardCheckpointHandler())


def _step_dirs(directory: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the finished checkpoint directories, newest first."""
    found = []
    for entry in directory.iterdir() if directory.is_dir() else ():
        suffix = entry.name[len(_STEP_PREFIX) :]
        if entry.name.startswith(_STEP_PREFIX) and suffix.isdigit() and entry.is_dir():
            found.append((int(suffix), entry))
    return sorted(found, reverse=True)


def _temporary_dirs(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.name.startswith(_TMP_PREFIX)) if directory.is_dir() else []


def save_checkpoint(directory: PathLike, step: int, state: Any, *, config: Any = None, keep: int = 3) -> Path:
    """Saves ``state`` (any pytree of arrays / typed PRNG keys) as checkpoint ``step``, atomically.

    Afterwards, checkpoints newer than ``step`` (left by an abandoned, longer run of the same
    directory, which restore_latest would otherwise prefer) and all but the newest ``keep`` are
    deleted, as are ``.tmp-`` directories of earlier, killed saves.

    Args:
      directory: the checkpoints directory (made if missing).
      step: iterations done.
      state: the pytree.
      config: a dataclass instance stored in ``meta.json`` (``config_to_json``), or None.
      keep: how many checkpoints to keep (>= 1).

    Returns:
      the checkpoint's directory.
    """
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for stale in _temporary_dirs(directory):  # single writer per run directory: these are dead saves
        shutil.rmtree(stale, ignore_errors=True)

    leaves = jax.tree_util.tree_leaves(state)
    described = _describe_leaves(state)
    key_impls = [str(jax.random.key_impl(leaf)) if _is_typed_key(leaf) else None for leaf in leaves]
    host = [np.asarray(jax.device_get(jax.random.key_data(leaf) if _is_typed_key(leaf) else leaf)) for leaf in leaves]
    # orbax refuses zero-size arrays; they carry no data, so the template's shape suffices
    stored = {f"leaf_{i:05d}": array for i, array in enumerate(host) if array.size}

    final = directory / f"{_STEP_PREFIX}{step:08d}"
    tmp = directory / f"{_TMP_PREFIX}{final.name}-{uuid.uuid4().hex}"
    tmp.mkdir()
    if stored:
        ocp, checkpointer = _orbax_checkpointer()
        checkpointer.save(tmp / "state", args=ocp.args.StandardSave(stored))
    meta = {
        "format": _FORMAT_VERSION,
        "step": int(step),
        "config": None if config is None else config_to_json(config),
        "leaves": [
            dict(leaf, key_impl=impl, stored=f"leaf_{i:05d}" in stored)
            for i, (leaf, impl) in enumerate(zip(described, key_impls))
        ],
    }
    _write_json(tmp / "meta.json", meta)
    files = sorted(p for p in tmp.rglob("*") if p.is_file())
    manifest = {
        "algorithm": "sha256",
        "files": {p.relative_to(tmp).as_posix(): {"sha256": _sha256(p), "size": p.stat().st_size} for p in files},
    }
    _write_json(tmp / "manifest.json", manifest)  # last: its presence means the rest is complete
    _fsync_directory(tmp)

    if final.exists():  # re-saving a step (after resuming from an older checkpoint)
        trash = directory / f"{_TMP_PREFIX}replaced-{final.name}-{uuid.uuid4().hex}"
        final.rename(trash)
        tmp.rename(final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        tmp.rename(final)
    _fsync_directory(directory)

    for other_step, path in _step_dirs(directory):
        if other_step > step:
            shutil.rmtree(path, ignore_errors=True)
    for _, path in [(s, p) for s, p in _step_dirs(directory) if s <= step][keep:]:
        shutil.rmtree(path, ignore_errors=True)
    return final


def _verify(path: Path) -> str | None:
    """Why checkpoint ``path`` is unusable, or None if its manifest checks out."""
    manifest_path = path / "manifest.json"
    if not manifest_path.is_file():
        return "manifest.json is missing (the save did not finish)"
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        files = manifest["files"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        return f"manifest.json is unreadable ({error})"
    if "meta.json" not in files:
        return "manifest.json does not list meta.json"
    for name, expected in files.items():
        file = path / name
        if not file.is_file():
            return f"{name} is missing"
        if file.stat().st_size != expected["size"]:
            return f"{name} has {file.stat().st_size} bytes, expected {expected['size']}"
        if _sha256(file) != expected["sha256"]:
            return f"{name} fails its sha256 checksum"
    return None


def _check_template(meta: dict[str, Any], template: Any, path: Path) -> None:
    saved, wanted = meta["leaves"], _describe_leaves(template)
    fields = ("path", "shape", "dtype", "key_dtype")
    saved_view = [{k: leaf[k] for k in fields} for leaf in saved]
    if saved_view == wanted:
        return
    if len(saved) != len(wanted):
        detail = f"it has {len(saved)} leaves, the current state {len(wanted)}"
    else:
        first = next(i for i, (a, b) in enumerate(zip(saved_view, wanted)) if a != b)
        detail = f"leaf {wanted[first]['path']}: saved {saved_view[first]}, current {wanted[first]}"
    raise CheckpointError(f"checkpoint {path} does not fit the current training state ({detail})")


def _as_template_leaf(array: np.ndarray, leaf_meta: dict[str, Any], template_leaf: Any) -> Any:
    if leaf_meta["key_impl"] is not None:
        return jax.random.wrap_key_data(array, impl=leaf_meta["key_impl"])
    if isinstance(template_leaf, (np.ndarray, np.generic)):
        return array if isinstance(template_leaf, np.ndarray) else array[()]
    if isinstance(template_leaf, (bool, int, float, complex)):
        return array.item()
    return jax.numpy.asarray(array)


def restore_latest(directory: PathLike, template: Any) -> Restored | None:
    """Restores the newest complete, undamaged checkpoint in ``directory``.

    Damaged or unfinished checkpoints (missing/unreadable manifest, a file missing, of the wrong
    size or failing its checksum) and ``.tmp-`` directories are reported with a ``UserWarning``
    naming them and skipped.

    Args:
      directory: the checkpoints directory.
      template: a pytree with the state's structure: arrays, or ``jax.ShapeDtypeStruct`` (e.g.
        ``jax.eval_shape(init_fn, key)``). Leaves come back as jax arrays (numpy arrays / Python
        scalars where the template has those; typed PRNG keys re-wrapped).

    Returns:
      ``Restored(step, state, meta)``, or None when there is no checkpoint at all.

    Raises:
      CheckpointError: checkpoints exist but all are damaged, or the newest undamaged one does not
        match the template (different structure, shapes or dtypes).
    """
    directory = Path(directory)
    for tmp in _temporary_dirs(directory):
        warnings.warn(f"ignoring unfinished checkpoint save {tmp}", stacklevel=2)
    candidates = _step_dirs(directory)
    for step, path in candidates:
        problem = _verify(path)
        if problem is not None:
            warnings.warn(f"skipping damaged checkpoint {path}: {problem}", stacklevel=2)
            continue
        meta = json.loads((path / "meta.json").read_text(encoding="utf-8"))
        _check_template(meta, template, path)
        template_leaves, treedef = jax.tree_util.tree_flatten(template)
        arrays: dict[str, np.ndarray] = {}
        if any(leaf["stored"] for leaf in meta["leaves"]):
            ocp, checkpointer = _orbax_checkpointer()
            abstract = {  # shape/dtype structs: orbax then returns numpy arrays without a template copy
                f"leaf_{i:05d}": jax.ShapeDtypeStruct(tuple(leaf["shape"]), jax.numpy.dtype(leaf["dtype"]))
                for i, leaf in enumerate(meta["leaves"])
                if leaf["stored"]
            }
            try:
                arrays = checkpointer.restore(path / "state", args=ocp.args.StandardRestore(abstract))
            except Exception as error:  # the bytes are as written, so this is not damage: report it
                raise CheckpointError(f"cannot read checkpoint {path}: {error}") from error
        leaves = []
        for i, (leaf_meta, template_leaf) in enumerate(zip(meta["leaves"], template_leaves)):
            name = f"leaf_{i:05d}"
            if leaf_meta["stored"]:
                array = np.asarray(arrays[name])
            else:
                array = np.zeros(leaf_meta["shape"], jax.numpy.dtype(leaf_meta["dtype"]))
            leaves.append(_as_template_leaf(array, leaf_meta, template_leaf))
        return Restored(step=step, state=jax.tree_util.tree_unflatten(treedef, leaves), meta=meta)
    if candidates:
        raise CheckpointError(f"no usable checkpoint in {directory}: all {len(candidates)} are damaged")
    return None
