"""The README's library example runs as written, and the README shows the two commands CI relies on."""
from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_starts_with_the_two_commands(repo_root):
    head = (repo_root / "README.md").read_text().split("\n## ", 1)[0]
    assert "make demo" in head and "make test" in head


def test_readme_library_example_runs(repo_root, tmp_path):
    blocks = _python_blocks((repo_root / "README.md").read_text())
    assert blocks, "README has no python example"
    script = tmp_path / "example.py"
    # Append an independent check of what the example printed: the paired transform must map measured onto model.
    script.write_text(blocks[0] + "\nimport json\nprint('CHECK', json.dumps({'T': res.T.tolist(), "
                      "'m': model_pts.tolist(), 'q': measured_pts.tolist(), 'deg': float(np.degrees(np.arccos("
                      "(np.trace(out.T_target_source[:3, :3]) - 1) / 2)))}))\n")
    proc = subprocess.run([sys.executable, str(script)], cwd=repo_root, capture_output=True, text=True,
                          timeout=120, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    import json
    check = json.loads(proc.stdout.rsplit("CHECK", 1)[1])
    T, m, q = (np.array(check[k]) for k in ("T", "m", "q"))
    np.testing.assert_allclose(q @ T[:3, :3].T + T[:3, 3], m, atol=1e-9)
    # The data README: bun0 -> bun4 is a rotation of roughly 28 degrees.
    assert 20.0 < check["deg"] < 35.0
