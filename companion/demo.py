"""`make demo`: the bundled simulator and the companion flying together over 127.0.0.1.

Starts `flightsim run configs/scenarios/demo.toml` and `companion run --engage` as two real
processes, flies 180 s of sim time, stops both by PID, scores the estimates against the sim's truth
and writes ``out/demo/`` (summary.json, plots, overlay video, tlogs). See companion.live.demo.
The paper's Table 1 experiment, which was the interim demo, is `companion experiment kalman`.
"""

import os
import sys

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # as the companion CLI does

from companion.live.demo import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
