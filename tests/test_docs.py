"""The documentation site builds with mkdocs --strict (no broken links, every page in the nav)."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    out = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert os.path.exists(tmp_path / "site" / "index.html")


def test_every_docs_page_is_in_the_nav():
    import re

    nav = open(os.path.join(ROOT, "mkdocs.yml")).read()
    listed = set(re.findall(r"([\w\-]+\.md)", nav))
    pages = {f for f in os.listdir(os.path.join(ROOT, "docs")) if f.endswith(".md")}
    assert pages <= listed, f"pages missing from mkdocs.yml nav: {sorted(pages - listed)}"
