"""mkdocs hook: the repository's pictures that the pages show (``scenes/assets/*.jpg``)
join the site under the same paths, so a page links them as the README did, and one copy
of each lives in the repository."""

from __future__ import annotations

from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files

SHARED = ("scenes/assets/*.jpg",)


def on_files(files: Files, config: MkDocsConfig) -> Files:
    root = Path(config["config_file_path"]).parent
    for pattern in SHARED:
        for p in sorted(root.glob(pattern)):
            files.append(
                File(
                    p.relative_to(root).as_posix(),
                    src_dir=str(root),
                    dest_dir=config["site_dir"],
                    use_directory_urls=config["use_directory_urls"],
                )
            )
    return files
