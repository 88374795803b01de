"""cefsim — the CEF fault-injection simulator (pure library: no HTTP, Celery or SQL).

Implements the method of "Characterizing and Improving the Resilience of Accelerators
in Autonomous Robots": geometry (robots, motion sets, environments), bit-accurate
collision-detection-module (CDM) memory images, Phase 1 (CEF of every stored bit),
Phase 2 (SDC-C probability), FIT/SIL and selective mitigation.
"""

__version__ = "0.1.0"
