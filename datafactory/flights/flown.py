"""The poses a pilot flew, as a poses file (``datafactory poses``): the states it visits,
for ``[poses] file`` to label (DAgger: the teacher's labels where the learner goes).

Every pose of every flight is taken, the start first, the pose a collision ended the
flight at included (the move that collided is never reached, so every pose is one the
flight's collision rule let the pilot stand at). Flight ``i`` lies in the scene
``scene_for_shard(manifest, i)`` of the flights' manifest, as the flight itself did.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from datafactory.errors import OutDirError
from datafactory.flights.fly import policy_dir
from datafactory.io.rundir import RunDir
from datafactory.pipeline import scene_for_shard
from datafactory.posefile import PoseFile, scenes_key

FLIGHT_NAME = re.compile(r"flight-(\d{5,})\.npz")


def flown_poses(out: Path, policies: Sequence[str] = (), modes: Sequence[str] = ()) -> PoseFile:
    """The poses of the flights in a ``datafactory fly`` output ``out`` (only those of
    ``policies`` and ``modes`` when given), ordered by mode, policy folder, flight and step.
    Its ``source["read"]``: per ``mode/policy folder``, the flights and poses read and how
    the flights ended."""
    out = Path(out)
    man = RunDir(out).state_manifest("is it a `datafactory fly` output?")
    root = out / "flights"
    if not root.is_dir():
        raise OutDirError(f"{out}: no flights/ folder; is it a `datafactory fly` output?")
    want_dirs = {policy_dir(p) for p in policies}
    n_scenes = man.scenes.n_scenes
    poses: list[np.ndarray] = []
    scenes: list[np.ndarray] = []
    per: dict[str, dict] = {}
    for mode_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        if modes and mode_dir.name not in modes:
            continue
        for pol_dir in sorted(p for p in mode_dir.iterdir() if p.is_dir()):
            if want_dirs and pol_dir.name not in want_dirs:
                continue
            rec = per.setdefault(
                f"{mode_dir.name}/{pol_dir.name}", {"flights": 0, "poses": 0, "ends": {}}
            )
            for f in sorted(pol_dir.iterdir()):
                m = FLIGHT_NAME.fullmatch(f.name)
                if m is None:
                    continue  # a temporary file a kill left, or something not ours
                with np.load(f, allow_pickle=False) as z:
                    p = np.asarray(z["poses"], np.float64)
                    end = str(z["end"])
                sid = scene_for_shard(man, int(m.group(1)), n_scenes)
                poses.append(p)
                scenes.append(np.full(len(p), sid, np.int64))
                rec["flights"] += 1
                rec["poses"] += len(p)
                rec["ends"][end] = rec["ends"].get(end, 0) + 1
    if not poses:
        what = f" of {', '.join(policies)}" if policies else ""
        raise OutDirError(f"{out}: no finished flight{what} to read poses from")
    source = {
        "flights": str(out.resolve()),
        "manifest_hash": man.hash(),
        "read": per,
    }
    return PoseFile(
        np.concatenate(poses),
        np.concatenate(scenes),
        scenes_key(man.run.seed, man.scenes.model_dump(mode="json")),
        source,
    )
