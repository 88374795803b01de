"""Versions of the code that makes each kind of artifact (SPEC §13).

Every content key includes the version of the step that made the artifact, so a
changed encoder or engine never reuses a stale result: bump a kind's number whenever
the bytes it produces for the same inputs can change. Geometry (motion sets,
environments) has its own ``cefsim.store.GEOMETRY_VERSION`` inside its keys.
This module imports nothing, so the API can build keys without the simulator.
"""

from __future__ import annotations

STEP_VERSIONS: dict[str, int] = {
    "image": 1,  # accelerator encoders (cefsim.accelerators)
    "access": 1,  # reads per word (cefsim.accelerators.access_counts)
    "phase1": 2,  # the Phase 1 engine (cefsim.phase1); 2: the key holds the index of the parts (Phase1Index)
    "plan": 3,  # Phase 2 sampling (cefsim.analysis.phase2.plan_phase2); 2: exhaustive plans list no sites; 3: later rounds hold positions, mapped to sites by the shards
    "counts": 1,  # Phase 2 kernels (cefsim.analysis.kernels)
    "events": 3,  # mcu (SPEC §15): event Phase 1 parts, event sampling plans and counts (cefsim.mcu); 2: size 1 not sampled (the single bits); 3: plans and summaries stored as npz (archive.NpzRecord), not JSON
    "placement": 3,  # placement maps (cefsim.analysis.mitigation.placement_map); 2: access frequency on the density's environments; 3: mcu size 1 from the single-bit model
}


def versioned(kind: str, key: str) -> str:
    """``key`` under the current version of ``kind``: ``"<kind>.v<N>/<key>"``."""
    return f"{kind}.v{STEP_VERSIONS[kind]}/{key}"
