"""The benchmark (``pip install 'virl[bench]'``): the paper's tasks x methods x held-out
embodiments x seeds in one resumable command, on a local process pool or on Ray.

    virl-bench run --tasks extrapolation-2to3 --methods virl,xirl --embodiments long_stick \\
        --seeds 3 --budget cpu --out bench/cpu
    virl-bench report bench/cpu          # bench/cpu/report/summary.md, figures, CSVs
    virl-bench collect elsewhere/bench/cpu --into bench/cpu --results-only

- :mod:`virl.bench.grid`: the grid's data (``conf/grid.yaml``) and its expansion into stages;
- :mod:`virl.bench.store`: a stage's folder (named by the hash of its config), done or not;
- :mod:`virl.bench.stages`: what each kind of stage runs (the wheel's own Rust jobs and SAC);
- :mod:`virl.bench.executors`: the local pool and the Ray executor;
- :mod:`virl.bench.collect`: finished stages of other folders (other machines) gathered into one;
- :mod:`virl.bench.report`: CSVs, figures in the paper's layout, the Markdown summary;
- :mod:`virl.bench.cli`: ``virl-bench`` / ``python -m virl.bench``.
"""

from __future__ import annotations

from virl.bench.grid import expand, load_grid
from virl.bench.store import Stage

__all__ = ["Stage", "expand", "load_grid"]
