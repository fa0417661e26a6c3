"""``python -m virl.bench``: see :mod:`virl.bench.cli`."""

from virl.bench.cli import main

main()
