"""DeepShape with ``mirror=True`` (D4 average) on a slice of a bench dataset.

Usage (the D4 figure in RESULTS.md; two halves, one per core)::

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/eval_deepshape_mirror.py DATA 0 500 1 OUT
    OMP_NUM_THREADS=1 taskset -c 1 python benchmarks/eval_deepshape_mirror.py DATA 500 1000 1 OUT

writes ``OUT/d4_{lo}_{mirror}.json`` (estimates, truths, seconds per source); then
``python benchmarks/eval_deepshape_mirror.py --summary OUT`` prints RMSE and ρ.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--summary":
        e, g = [], []
        for f in sorted(Path(sys.argv[2]).glob("d4_*.json")):
            d = json.loads(f.read_text())
            e += d["e"]
            g += d["g"]
        from radioshear.metrics import shape_metrics

        met = shape_metrics(g, e, np.zeros(len(e), int), [])
        print(f"{len(e)} sources: RMSE {np.round(met['rmse'], 4)}, "
              f"rho {np.round(met['pearson'], 5)}")
        return
    if len(sys.argv) != 6:
        sys.exit(__doc__)
    from radioshear.io.dataset import Dataset
    from radioshear.methods import get_method

    data, lo, hi, mirror, out = (sys.argv[1], int(sys.argv[2]), int(sys.argv[3]),
                                 sys.argv[4] == "1", Path(sys.argv[5]))
    ds = Dataset(data)
    obs = [ds.observation(i) for i in range(lo, hi)]
    m = get_method("deepshape", mirror=mirror, threads=1)
    t0 = time.perf_counter()
    res = m.measure_many(obs)
    dt = (time.perf_counter() - t0) / len(obs)
    out.mkdir(parents=True, exist_ok=True)
    rec = {"e": [[r.e1, r.e2] for r in res],
           "g": [[o.catalogue["g1"], o.catalogue["g2"]] for o in obs], "dt": dt}
    (out / f"d4_{lo}_{int(mirror)}.json").write_text(json.dumps(rec))
    print(lo, hi, f"{dt:.3f} s/source")


if __name__ == "__main__":
    main()
