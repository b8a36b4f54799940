"""mkdocs hooks of the documentation site (mkdocs.yml names this file under ``hooks:``).

* ``on_files``: adds the pages that live outside docs/, where a reader of the repository
  finds them: the notebooks (``notebooks/*.ipynb``, rendered by mkdocs-jupyter as stored,
  never executed), the experiment results (``experiments/README.md``), the benchmarks
  (``benchmarks/README.md`` and its figures), the two-sphere table's accuracy
  (``jaxsd/data/README.md``) and the changelog. It runs before mkdocs-jupyter's own
  ``on_files`` (higher priority), so that the notebooks become notebook pages.
* ``on_page_markdown``: rewrites the links of those pages into ``docs/`` (written for a reader
  of the repository, ``../docs/figures/x.png`` from ``experiments/README.md``) to the site's
  paths, and writes the ``--help`` of every ``jaxsd`` command into the command
  line page, in place of the marker ``<!-- jaxsd-cli-help -->``, so the site shows the
  options of the installed code.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent

#: Site path -> file in the repository, besides the notebooks.
PAGES = {
    "results.md": "experiments/README.md",
    "benchmarks/index.md": "benchmarks/README.md",
    "two-sphere-table.md": "jaxsd/data/README.md",
    "changelog.md": "CHANGELOG.md",
}

CLI_MARKER = "<!-- jaxsd-cli-help -->"

#: Width of the rendered help (argparse reads the terminal's otherwise).
HELP_COLUMNS = "100"


@event_priority(100)
def on_files(files, config):
    # The notebooks keep their path relative to the repository root (their source folder):
    # mkdocs-jupyter's notebook pages read the file from the source folder and path.
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        uri = path.relative_to(ROOT).as_posix()
        files.append(File(uri, str(ROOT), config["site_dir"], config["use_directory_urls"]))
    extra = {site: ROOT / source for site, source in PAGES.items()}
    for path in sorted((ROOT / "benchmarks" / "figures").glob("*.png")):
        extra[f"benchmarks/figures/{path.name}"] = path
    for site_path, source in extra.items():
        files.append(File.generated(config, site_path, abs_src_path=str(source)))
    return files


def _cli_help() -> str:
    from jaxsd import _cli

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_COLUMNS
    try:
        parser = _cli._parser()
        sections = [("jaxsd --help", parser)]
        for action in parser._subparsers._group_actions:  # the sub-commands, in order
            sections += [(f"jaxsd {name} --help", sub) for name, sub in action.choices.items()]
        blocks = []
        for title, sub in sections:
            buffer = io.StringIO()
            with contextlib.redirect_stdout(buffer):
                sub.print_help()
            blocks.append(f"### `{title}`\n\n```text\n{buffer.getvalue().rstrip()}\n```\n")
        return "\n".join(blocks)
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous


def _docs_links(markdown: str, site_path: str, source: str) -> str:
    """Links from ``source`` (a repository path) into ``docs/``, as seen from ``site_path``."""
    to_docs = os.path.relpath("docs", os.path.dirname(source) or ".")
    to_site_root = os.path.relpath(".", os.path.dirname(site_path) or ".")
    prefix = "" if to_site_root == "." else to_site_root + "/"
    return markdown.replace(f"]({to_docs}/", f"]({prefix}")


def on_page_markdown(markdown, page, config, files):
    if CLI_MARKER in markdown:
        return markdown.replace(CLI_MARKER, _cli_help())
    site_path = page.file.src_uri
    if site_path in PAGES:
        return _docs_links(markdown, site_path, PAGES[site_path])
    return markdown
