"""The resolved ``[train]`` of a run (``datafactory train`` and the size curve read it)."""

from __future__ import annotations

from pathlib import Path

from datafactory.config.train import TrainSection


def train_config(
    run_dir: Path,
    config: Path | None,
    epochs: int | None = None,
    size: str | None = None,
    stages: str | None = None,
) -> TrainSection:
    """The resolved ``[train]``: ``--config``'s (else the run's own manifest's), then the
    command-line overrides, validated as a manifest's section is. ``depth_weights`` and
    ``pixel_weights`` are relative to the ``--config`` file."""
    from datafactory.io.rundir import RunDir
    from datafactory.manifest import load_manifest, parse_manifest

    if config is not None:
        section = load_manifest(config, check_files=False).train.model_dump(mode="json")
        source = str(config)
        for key in ("depth_weights", "pixel_weights"):  # relative to the manifest, as files are
            if section[key] is not None and not Path(section[key]).expanduser().is_absolute():
                section[key] = str((config.parent / section[key]).resolve())
        section["extra_runs"] = [
            r
            if Path(r).expanduser().is_absolute() or "://" in r
            else str((config.parent / r).resolve())
            for r in section.get("extra_runs", [])
        ]
    else:
        rd = RunDir.at(run_dir)
        section = rd.read_index()["manifest"].get("train", {})
        source = f"{rd.index_path} [manifest]"
    overrides = {"epochs": epochs, "size": size, "stages": stages}
    section.update({k: v for k, v in overrides.items() if v is not None})
    return parse_manifest({"train": section}, source).train
