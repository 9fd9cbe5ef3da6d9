"""`datafactory verify DIR`: every shard's checksums, schema, value ranges and label consistency.

Each complaint is one line naming the array and what is wrong; a shard is good when it
has none. The schema is :data:`datafactory.io.schema.ARRAYS`, the table the shard writer
uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from datafactory.errors import ShardError
from datafactory.io.location import Location
from datafactory.io.rundir import RunDir
from datafactory.io.schema import ARRAYS, required
from datafactory.io.shard import checksum_problems, open_group, read_array, read_manifest
from datafactory.manifest import LabelsSection

GOTO_TOL_PX = 1e-4
ROTATION_TOL = 1e-6


@dataclass(frozen=True)
class ShardReport:
    name: str
    problems: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def check_schema(arrays: dict, dims: dict[str, int], labels: bool) -> list[str]:
    """Missing arrays, wrong shapes and dtypes (``arrays``: name -> anything with .shape,
    .dtype), against :data:`datafactory.io.schema.ARRAYS`."""
    must = {a.name for a in required(labels)}
    out = []
    for sp in ARRAYS:
        name, shape, dtype = sp.name, sp.shape, sp.dtype
        if name not in arrays:
            if name in must:
                out.append(f"array {name!r} is missing")
            continue
        a = arrays[name]
        want = tuple(dims.get(s, s) if isinstance(s, str) else s for s in shape)
        if tuple(a.shape) != want:
            out.append(
                f"array {name!r}: shape {_fmt(tuple(a.shape))}, expected {_fmt(want)} "
                f"({', '.join(str(s) for s in shape)})"
            )
        if a.dtype != np.dtype(dtype):
            out.append(f"array {name!r}: dtype {a.dtype}, expected {dtype}")
    return out


def _first(mask: np.ndarray) -> str:
    idx = np.argwhere(mask)
    return f"{int(mask.sum())} entries, first at {tuple(int(i) for i in idx[0])}"


def check_ranges(a: dict[str, np.ndarray], h: int, w: int) -> list[str]:
    """Value ranges: finite non-negative depth, rigid poses, labels inside the image."""
    out = []
    if "depth" in a:
        d = a["depth"]
        bad = ~np.isfinite(d) | (d < 0)
        if bad.any():
            out.append(f"array 'depth': not finite or negative ({_first(bad)})")
    if "pose" in a and a["pose"].ndim == 3 and a["pose"].shape[1:] == (4, 4):
        T = a["pose"]
        R = T[:, :3, :3]
        err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = ~(err < ROTATION_TOL) | ~(np.abs(det - 1) < ROTATION_TOL)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            out.append(
                f"array 'pose': rotation not orthonormal in {int(bad.sum())} samples, first "
                f"sample {i} (|R R^T - I| = {err[i]:.2g}, det = {det[i]:.6f})"
            )
        if not np.allclose(T[:, 3], [0, 0, 0, 1]):
            out.append("array 'pose': bottom row is not (0, 0, 0, 1)")
    for name in ("goto", "lookat"):
        if name in a and a[name].ndim == 2 and a[name].shape[1] == 2:
            p = a[name].astype(np.float64)
            bad = (
                ~np.isfinite(p).all(1)
                | (p[:, 0] < 0)
                | (p[:, 0] > w - 1)
                | (p[:, 1] < 0)
                | (p[:, 1] > h - 1)
            )
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                out.append(
                    f"array {name!r}: outside the {w}x{h} image in {int(bad.sum())} samples, "
                    f"first sample {i} = ({p[i, 0]:.3f}, {p[i, 1]:.3f})"
                )
    if "unseen_count" in a:
        c = a["unseen_count"]
        bad = (c < 0) | (c > h * w)
        if bad.any():
            out.append(f"array 'unseen_count': outside [0, H*W = {h * w}] ({_first(bad)})")
        if "candidate_valid" in a and a["candidate_valid"].shape == c.shape:
            bad = ~a["candidate_valid"] & (c != 0)
            if bad.any():
                out.append(
                    f"array 'unseen_count': non-zero for an invalid candidate ({_first(bad)})"
                )
        if "unseen_centroid" in a and a["unseen_centroid"].shape == (*c.shape, 2):
            m = a["unseen_centroid"].astype(np.float64)
            has = c > 0
            inside = (
                np.isfinite(m).all(-1)
                & (m[..., 0] >= 0)
                & (m[..., 0] <= w - 1)
                & (m[..., 1] >= 0)
                & (m[..., 1] <= h - 1)
            )
            bad = has & ~inside
            if bad.any():
                out.append(
                    f"array 'unseen_centroid': not inside the image where the count is > 0 ({_first(bad)})"
                )
            bad = ~has & ~np.isnan(m).all(-1)
            if bad.any():
                out.append(f"array 'unseen_centroid': not NaN where the count is 0 ({_first(bad)})")
    return out


def check_consistency(
    a: dict[str, np.ndarray],
    h: int,
    w: int,
    non_exposing_fraction: float,
    fallback_row: float | None = None,
) -> list[str]:
    """The stored goto and lookat equal goto_lookat() of the stored counts and centroids
    (the fallback on ``fallback_row`` when given); ``blocked``, where stored, is "no
    candidate valid"."""
    from datafactory.labels.weighting import goto_lookat

    need = (
        "goto",
        "lookat",
        "non_exposing",
        "unseen_count",
        "unseen_centroid",
        "candidate_pixels",
        "depth",
    )
    if any(k not in a for k in need):
        return []
    out = []
    bad_goto, bad_look, bad_ne = [], [], []
    n = len(a["goto"])
    try:
        for i in range(n):
            g, m, ne = goto_lookat(
                a["unseen_count"][i],
                a["unseen_centroid"][i],
                a["candidate_pixels"],
                a["depth"][i],
                (h, w),
                non_exposing_fraction,
                fallback_row,
                a["unseen_pixels"][i] if "unseen_pixels" in a else None,
            )
            dg = float(np.hypot(*(a["goto"][i].astype(np.float64) - g)))
            dm = float(np.hypot(*(a["lookat"][i].astype(np.float64) - m)))
            if not dg <= GOTO_TOL_PX:
                bad_goto.append((i, a["goto"][i], g, dg))
            if not dm <= GOTO_TOL_PX:
                bad_look.append((i, a["lookat"][i], m, dm))
            if bool(a["non_exposing"][i]) != ne:
                bad_ne.append(i)
    except (IndexError, ValueError) as exc:  # shapes already reported by the schema check
        return [f"labels: cannot recompute goto/lookat ({exc})"]
    for name, bad in (("goto", bad_goto), ("lookat", bad_look)):
        if bad:
            i, got, want, d = bad[0]
            out.append(
                f"array {name!r}: disagrees with the stored counts and centroids in {len(bad)} "
                f"samples, first sample {i}: stored ({got[0]:.3f}, {got[1]:.3f}), counts give "
                f"({want[0]:.3f}, {want[1]:.3f}), off by {d:.3g} px"
            )
    if bad_ne:
        out.append(
            f"array 'non_exposing': disagrees with the stored counts in {len(bad_ne)} samples, "
            f"first sample {bad_ne[0]}"
        )
    if "blocked" in a and "candidate_valid" in a:
        want_b = ~np.asarray(a["candidate_valid"]).any(axis=1)
        bad_b = np.flatnonzero(np.asarray(a["blocked"]) != want_b)
        if bad_b.size:
            out.append(
                f"array 'blocked': is not 'no candidate valid' in {bad_b.size} samples, "
                f"first sample {int(bad_b[0])}"
            )
    return out


def verify_shard(zpath: Location, mpath: Location, man: dict | None) -> ShardReport:
    """All checks of one shard."""
    name = zpath.name
    try:
        rec = read_manifest(mpath)
    except ShardError as exc:  # truncated or garbled: this shard is bad, the others still count
        return ShardReport(name, [str(exc)])
    if rec is None:
        return ShardReport(name, [f"no shard manifest {mpath.name} (the shard is not complete)"])
    problems = checksum_problems(zpath, rec)
    try:
        group = open_group(zpath)
    except Exception:  # noqa: BLE001 - already reported by checksum_problems
        return ShardReport(name, problems)
    arrays: dict[str, np.ndarray] = {}
    for k in group.array_keys():
        try:
            arrays[k] = read_array(group, k)
        except Exception:  # noqa: BLE001 - a corrupt chunk: reported by checksum_problems
            continue
    for k in sorted(set(arrays) - set(rec.get("arrays", {}))):
        problems.append(f"array {k!r} is not in the shard manifest")
    cam = (man or {}).get("camera", {})
    h, w = int(cam.get("height", 0)), int(cam.get("width", 0))
    if not h and "depth" in arrays and arrays["depth"].ndim == 3:
        h, w = arrays["depth"].shape[1:]
    labels_on = bool((man or {}).get("labels", {}).get("enabled", "goto" in arrays))
    n = int(rec.get("samples", len(arrays.get("pose", []))))
    n_cand = int(arrays["candidate_pixels"].shape[0]) if "candidate_pixels" in arrays else -1
    stored = dict(group.arrays())  # metadata, even where data is corrupt
    if n_cand < 0 and "candidate_pixels" in stored:
        n_cand = int(stored["candidate_pixels"].shape[0])
    schema = check_schema(stored, {"N": n, "H": h, "W": w, "K": n_cand}, labels_on)
    problems += [p for p in schema if p not in problems]
    problems += check_ranges(arrays, h, w)
    labels = recorded_labels((man or {}).get("labels", {}))
    problems += check_consistency(
        arrays, h, w, labels.non_exposing_fraction, labels.fallback_row(h)
    )
    return ShardReport(name, problems)


def recorded_labels(raw: dict) -> LabelsSection:
    """The ``[labels]`` a run recorded, validated, with the model's defaults for what it
    lacks; a run state written before ``fallback_2d`` existed made 2D data with
    ``"image"``. A record that does not validate is checked against the defaults."""
    try:
        return LabelsSection.model_validate({"fallback_2d": "image", **raw})
    except ValidationError:
        return LabelsSection(fallback_2d="image")


def verify_dataset(root: RunDir | Location | str) -> list[ShardReport]:
    """Verify every shard under ``DIR/shards`` (complete or not); one report per shard."""
    rd = RunDir.at(root)
    shards = rd.shards_dir
    if not shards.is_dir():
        raise ShardError(
            f"{rd}: no shards/ folder; verify a directory written by `datafactory run`"
        )
    man = rd.recorded_manifest()
    names = sorted(
        {p.name.removesuffix(".zarr") for p in shards.glob("shard-*.zarr")}
        | {p.name.removesuffix(".manifest.json") for p in shards.glob("shard-*.manifest.json")}
    )
    return [verify_shard(shards / f"{n}.zarr", shards / f"{n}.manifest.json", man) for n in names]
