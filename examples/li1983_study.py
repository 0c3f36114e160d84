"""The systematic-error study of Li Deren's paper (spec §6, §7): python examples/li1983_study.py --out DIR.

The same as ``orthoap study --out DIR``.
"""

from __future__ import annotations

import sys

from orthoap.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", *sys.argv[1:]]))
