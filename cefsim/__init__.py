"""cefsim — the CEF fault-injection simulator (pure library: no HTTP, Celery or SQL).

Implements the method of "Characterizing and Improving the Resilience of Accelerators
in Autonomous Robots": geometry (robots, motion sets, environments), bit-accurate
collision-detection-module (CDM) memory images, Phase 1 (CEF of every stored bit),
Phase 2 (SDC-C probability), FIT/SIL and selective mitigation.
"""

import os

__version__ = "0.1.0"

# Numba's parallel kernels run on OpenMP, whose idle threads spin for a while after each
# parallel region. On a shared machine (an API, workers and their pool processes on few
# cores) the spinning steals the CPU the other processes need, and campaigns of many small
# kernel calls ran 3-4x slower (measured: DECISIONS "OpenMP threads wait passively").
# Set before numba loads OpenMP; a caller's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
