"""Checkpoints and model files, written atomically (a temporary name, then a rename).

``OUT/checkpoints/last.pt`` holds everything a resume needs (weights, optimiser
momentum, RNG states, the history); ``OUT/model.pt`` only what inference needs (the size,
the depth range and the weights), which :class:`datafactory.train.policy.ModelPolicy`
and ``[train] depth_weights`` / ``pixel_weights`` read. Both load with
``weights_only=True``: plain containers and tensors, no pickled code.

``OUT/model.safetensors`` holds the same as ``model.pt`` in the safetensors format, the one
to hand to others (``models/NAME.safetensors``): its tensors are the two nets' weights,
named ``depth_net.<key>`` and ``pixel_net.<key>``; its metadata holds ``format``
(:data:`MODEL_FORMAT`) and ``record``, the JSON of everything else ``model.pt`` holds (the
size, the input and camera sizes, the depth range, which heads were trained, the epoch, the
resolved ``[train]``). Reading it parses a header and copies tensors: no code runs. A file
that cannot be read, or is not ours, is one :class:`~datafactory.errors.ModelFileError`.

A resume (:func:`resume`) loads the weights, the optimisers' momentum and the RNG state of
the last finished epoch, so on the CPU (with the same thread count) it continues
bit-identically; only :data:`RESUMABLE_CHANGES` may differ from the checkpoint's
``[train]``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from datafactory.errors import ManifestError, ModelFileError, ShardError
from datafactory.io.atomic import tmp_name
from datafactory.train.config import TrainSection

if TYPE_CHECKING:
    from datafactory.train.nets import GoToNet

MODEL_FORMAT = "datafactory-gotonet-1"
CHECKPOINT = Path("checkpoints") / "last.pt"
"""The latest epoch, everything a resume needs (relative to the training OUT)."""
MODEL = Path("model.pt")
"""The latest epoch's weights, for inference (relative to the training OUT)."""
MODEL_SAFETENSORS = Path("model.safetensors")
"""The same as :data:`MODEL`, as safetensors (relative to the training OUT)."""
SAFETENSORS_SUFFIX = ".safetensors"
NETS = ("depth_net", "pixel_net")
RESUMABLE_CHANGES = frozenset({"epochs", "num_workers", "device", "cache_in_memory", "test_flip"})
"""[train] settings a resume may change (the rest must equal the checkpoint's)."""


def save_atomic(obj: dict[str, Any], path: Path) -> None:
    """``torch.save`` to a temporary name in the same folder, fsync, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(path)
    try:
        with open(tmp, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_file(path: str | Path) -> dict[str, Any]:
    """A checkpoint or model file: ``.pt`` (``torch.load(weights_only=True)``) or
    ``.safetensors`` (:func:`read_model_file`); a train OUT folder means its model.pt (its
    model.safetensors where it has no model.pt)."""
    p = Path(path)
    if p.is_dir():
        p = (
            p / MODEL
            if (p / MODEL).is_file() or not (p / MODEL_SAFETENSORS).is_file()
            else p / MODEL_SAFETENSORS
        )
    if not p.is_file():
        raise ModelFileError(
            f"{path}: no such model file (a train OUT's model.pt, a .pt or .safetensors file)"
        )
    if p.suffix == SAFETENSORS_SUFFIX:
        return read_model_file(p)
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # a foreign, truncated or code-carrying pickle: say which
        raise ModelFileError(
            f"{p}: not a datafactory model file (torch.load with weights_only=True: "
            f"{type(exc).__name__}: {_first_line(exc)})"
        ) from None
    return check_record(obj, p)


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [""])[0][:160]


def save_safetensors(record: Mapping[str, Any], path: Path) -> None:
    """Write a :func:`model_file` record as safetensors (see the module's docstring),
    atomically."""
    from safetensors.torch import save

    tensors = {
        f"{net}.{k}": v.detach().cpu().contiguous()
        for net in NETS
        if record.get(net) is not None
        for k, v in record[net].items()
    }
    rest = {k: v for k, v in record.items() if k not in NETS and k != "format"}
    rest["nets"] = [net for net in NETS if record.get(net) is not None]
    data = save(tensors, metadata={"format": MODEL_FORMAT, "record": json.dumps(rest)})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_model_file(path: str | Path) -> dict[str, Any]:
    """A ``.safetensors`` model file read back as :func:`model_file`'s record, or one
    :class:`~datafactory.errors.ModelFileError` line: missing, truncated or corrupt, not
    ours (no ``format`` = :data:`MODEL_FORMAT` in its metadata), or its tensors not the
    nets its record names."""
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"{p}: no such model file")
    try:
        from safetensors import safe_open
    except ImportError as exc:
        raise ModelFileError(
            f"{p}: reading it needs safetensors: pip install 'datafactory[train]' ({exc})"
        ) from None
    try:
        with safe_open(str(p), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            keys = list(f.keys())
            if meta.get("format") != MODEL_FORMAT:
                raise ModelFileError(
                    f"{p}: a safetensors file, but not a datafactory model: its metadata has "
                    f"no format = {MODEL_FORMAT!r} ({len(keys)} tensors, e.g. {keys[:1]})"
                )
            tensors = {k: f.get_tensor(k) for k in keys}
    except ModelFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - the reader's own error, for any bad file
        raise ModelFileError(
            f"{p}: not a readable safetensors file (truncated or corrupt): "
            f"{type(exc).__name__}: {_first_line(exc)}"
        ) from None
    return _record_of(p, meta, tensors)


def _record_of(p: Path, meta: Mapping[str, str], tensors: dict[str, Any]) -> dict[str, Any]:
    try:
        rec = json.loads(meta.get("record", ""))
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{p}: its metadata 'record' is not JSON ({exc})") from None
    if not isinstance(rec, dict):
        raise ModelFileError(f"{p}: its metadata 'record' is not a JSON object")
    nets = rec.pop("nets", [])
    out: dict[str, Any] = {"format": MODEL_FORMAT, **rec}
    for net in NETS:
        state = {k[len(net) + 1 :]: v for k, v in tensors.items() if k.startswith(f"{net}.")}
        if (net in nets) != bool(state):
            raise ModelFileError(
                f"{p}: its record {'names' if net in nets else 'does not name'} a {net}, "
                f"and it holds {len(state)} {net}.* tensors"
            )
        out[net] = state or None
    stray = [k for k in tensors if not k.startswith(tuple(f"{n}." for n in NETS))]
    if stray:
        raise ModelFileError(f"{p}: tensors of no net of ours, e.g. {stray[0]!r}")
    return out


def check_record(obj: Any, path: str | Path) -> dict[str, Any]:
    """``obj`` if it is one of our model or checkpoint files, else one clear error."""
    if not isinstance(obj, dict) or obj.get("format") != MODEL_FORMAT:
        raise ModelFileError(
            f"{path}: not a datafactory model file (format {MODEL_FORMAT} expected)"
        )
    return obj


def net_state(rec: dict[str, Any], key: str) -> dict[str, Any] | None:
    """The ``depth_net`` or ``pixel_net`` weights of a model file, or of a checkpoint
    (whose ``model`` holds both, prefixed); None when it has none."""
    if rec.get(key) is not None:
        return rec[key]
    model = rec.get("model")
    if model is None:
        return None
    prefix = f"{key}."
    return {k[len(prefix) :]: v for k, v in model.items() if k.startswith(prefix)} or None


def model_file(
    model: GoToNet, cfg: TrainSection, cam_wh: tuple[int, int], epoch: int, blocked_head: bool
) -> dict[str, Any]:
    """What inference needs (``OUT/model.pt``); ``blocked_head``: whether the pixel net's
    blocked head was trained."""
    return {
        "format": MODEL_FORMAT,
        "size": cfg.size,
        "input_wh": list(model.size.input_wh),
        "camera_wh": list(cam_wh),
        "depth_min_m": cfg.depth_min_m,
        "depth_max_m": cfg.depth_max_m,
        "depth_net": model.depth_net.state_dict() if cfg.has_depth_net else None,
        "pixel_net": model.pixel_net.state_dict() if cfg.has_pixel_net else None,
        "blocked_head": blocked_head,
        "candidate_head": cfg.trains_pixels and cfg.candidate_weight > 0,
        "epoch": epoch,
        "train": cfg.model_dump(mode="json"),
    }


@dataclass(frozen=True)
class Epoch:
    """A finished epoch's state, as the checkpoint records it."""

    epoch: int
    model: GoToNet
    optimisers: Mapping[str, torch.optim.Optimizer]
    blocked_head: bool
    """Whether the pixel net's blocked head was trained (or loaded trained)."""
    history: list[dict[str, Any]]
    """``metrics.json``'s rows up to and including this epoch."""


def save_epoch(
    out: Path, state: Epoch, cfg: TrainSection, dataset_hash: str, cam_wh: tuple[int, int]
) -> None:
    """Write ``OUT/checkpoints/last.pt``, ``OUT/model.pt`` and ``OUT/model.safetensors``
    for ``state``."""
    record = {
        "format": MODEL_FORMAT,
        "epoch": state.epoch,
        "train": cfg.model_dump(mode="json"),
        "dataset_hash": dataset_hash,
        "model": state.model.state_dict(),
        "optimisers": {name: opt.state_dict() for name, opt in state.optimisers.items()},
        "blocked_head": state.blocked_head,
        "torch_rng": torch.get_rng_state(),
        "history": state.history,
    }
    save_atomic(record, out / CHECKPOINT)
    rec = model_file(state.model, cfg, cam_wh, state.epoch, state.blocked_head)
    save_atomic(rec, out / MODEL)
    save_safetensors(rec, out / MODEL_SAFETENSORS)


def prepare_out(out: Path, resume: bool) -> Path | None:
    """The checkpoint to resume from (None: start afresh); refuse an OUT that is not ours
    or that holds a training run we were not asked to resume."""
    ckpt = out / CHECKPOINT
    if out.exists() and not out.is_dir():
        raise ShardError(f"--out {out}: is a file, not a folder")
    ours = out.is_dir() and (out / "train.json").is_file()
    if out.is_dir() and not ours and any(p.name != ".lock" for p in out.iterdir()):
        raise ShardError(
            f"--out {out}: not empty and not a datafactory train folder (no train.json); "
            "choose another --out"
        )
    if ckpt.is_file():
        if not resume:
            raise ShardError(
                f"--out {out}: holds a training run (checkpoints/last.pt); pass --resume to "
                "continue it, or choose another --out"
            )
        return ckpt
    return None


def check_resume(ckpt: Mapping[str, Any], cfg: TrainSection, dataset_hash: str, path: Path) -> None:
    """Refuse a resume under other ``[train]`` settings (but :data:`RESUMABLE_CHANGES`) or
    on another dataset than the checkpoint's."""
    old = ckpt["train"]
    new = cfg.model_dump(mode="json")
    # a setting added since the checkpoint was written had its default then
    fields = TrainSection.model_fields
    diff = sorted(
        k for k in new if k not in RESUMABLE_CHANGES and old.get(k, fields[k].default) != new[k]
    )
    if diff:
        shown = ", ".join(f"{k} = {old.get(k)!r} -> {new[k]!r}" for k in diff)
        raise ManifestError(
            f"--resume {path}: [train] differs from the checkpoint's ({shown}); only "
            f"{', '.join(sorted(RESUMABLE_CHANGES))} may change; choose another --out"
        )
    if ckpt["dataset_hash"] != dataset_hash:
        raise ShardError(
            f"--resume {path}: the checkpoint was trained on another dataset "
            f"(manifest hash {ckpt['dataset_hash'][:12]}, this run's {dataset_hash[:12]})"
        )


@dataclass(frozen=True)
class Resumed:
    """Where a resumed run stands."""

    epoch: int
    """The last finished epoch."""
    history: list[dict[str, Any]]


def resume(
    path: Path,
    model: GoToNet,
    opts: Mapping[str, torch.optim.Optimizer],
    cfg: TrainSection,
    dataset_hash: str,
) -> Resumed:
    """Load checkpoint ``path`` into ``model``, ``opts`` and torch's RNG, after
    :func:`check_resume`."""
    ck = torch.load(path, map_location="cpu", weights_only=True)
    check_resume(ck, cfg, dataset_hash, path)
    model.load_state_dict(ck["model"])
    for name, opt in opts.items():
        opt.load_state_dict(ck["optimisers"][name])
    torch.set_rng_state(ck["torch_rng"])
    return Resumed(int(ck["epoch"]), list(ck["history"]))
