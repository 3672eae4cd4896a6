#!/usr/bin/env python3
"""`make demo`: for now the live message-layer demo (tools/demo_cloud.py); later issues grow the full demo here."""
from __future__ import annotations

import pathlib
import runpy
import sys

if __name__ == "__main__":
    sys.argv[0] = str(pathlib.Path(__file__).with_name("demo_cloud.py"))
    runpy.run_path(sys.argv[0], run_name="__main__")
