"""``python -m zjhvo``: the same command line as ``zjhvo``."""

from .cli import main

main(prog_name="zjhvo")
