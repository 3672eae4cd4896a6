"""docs/architecture.md's pictures are drawn from the code (tools/architecture.py); this fails when they are stale."""
from __future__ import annotations

import os
import subprocess
import sys


def test_the_architecture_page_is_not_stale(repo_root):
    proc = subprocess.run([sys.executable, str(repo_root / "tools" / "architecture.py"), "--check"], cwd=repo_root,
                          capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr + proc.stdout


def test_a_stale_page_is_caught(repo_root, tmp_path, monkeypatch):
    """The checker on a page whose generated block was edited by hand: it must say the page is stale."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("architecture", repo_root / "tools" / "architecture.py")
    arch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(arch)
    page = tmp_path / "architecture.md"
    good = arch.render(f"# A\n\n{arch.BEGIN}\n{arch.END}\n", arch.BEGIN + "\nthe picture\n" + arch.END)
    page.write_text(good.replace("the picture", "an old picture"))
    monkeypatch.setattr(arch, "PAGE", page)
    monkeypatch.setattr(arch, "REPO", tmp_path)
    monkeypatch.setattr(arch, "generated", lambda: arch.BEGIN + "\nthe picture\n" + arch.END)
    assert arch.main(["--check"]) == 1
    assert arch.main([]) == 0 and page.read_text() == good
    assert arch.main(["--check"]) == 0
