"""``python -m virl.rl``: see :mod:`virl.rl.cli`."""

from virl.rl.cli import main

main()
