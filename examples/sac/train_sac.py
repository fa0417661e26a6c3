"""SAC on the VIRL Sweep-to-Goal environments with TorchRL: the package's ``python -m virl.rl``
(``virl/rl/``, installed with ``pip install virl[rl]``), kept here under its old name.

    python examples/sac/train_sac.py --preset cpu --env-id VIRL-SweepToGoal-3debris \\
        --embodiment gripper --seed 0 --out runs/sac-gripper-3debris [KEY=VALUE ...]
"""

from virl.rl.cli import main

if __name__ == "__main__":
    main()
