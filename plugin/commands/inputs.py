"""How commands find a block: a frame-measurement folder (COLMAP models: see the COLMAP adapter)."""

from __future__ import annotations

import argparse
from pathlib import Path

from orthoap.adapters.frame import is_frame_block, read_frame_block
from orthoap.block import Block
from orthoap.errors import AdapterError


def add_input_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="a frame-measurement folder (with block.txt)")


def load_input(args: argparse.Namespace) -> Block:
    path = Path(args.input)
    if is_frame_block(path):
        return read_frame_block(path)
    raise AdapterError("is neither a frame-measurement folder (block.txt) nor a known model folder", str(path))
