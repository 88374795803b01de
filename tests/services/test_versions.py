"""Artifacts are keyed by the version of the code that made them (SPEC §13): a changed
step version recomputes instead of reusing; an unchanged one reuses."""

from __future__ import annotations

import copy

from cefsim import versions

from .conftest import TINY_SPEC


def _spec(motion_seed: int, env_seed: int) -> dict:
    spec = copy.deepcopy(TINY_SPEC)
    spec["motion_set"]["seed"] = motion_seed
    spec["environments"]["seed"] = env_seed
    return spec


def _submit(client, spec: dict) -> dict:
    response = client.post("/v1/campaigns", json=spec)
    assert response.status_code == 202, response.text
    status = client.get(response.headers["Location"]).json()
    assert status["status"] == "succeeded", status
    return status


def test_changed_phase1_version_recomputes(client, monkeypatch):
    first = _submit(client, _spec(71, 1))
    assert first["progress"]["phase1"]["reused"] is False
    same = _submit(client, _spec(71, 2))  # same motion set and accelerator: Phase 1 reused
    assert same["progress"]["phase1"]["reused"] is True
    monkeypatch.setitem(versions.STEP_VERSIONS, "phase1", versions.STEP_VERSIONS["phase1"] + 1)
    bumped = _submit(client, _spec(71, 3))
    assert bumped["progress"]["phase1"]["reused"] is False  # a new engine version runs Phase 1 again
    assert bumped["progress"]["phase1"]["done"] == bumped["progress"]["phase1"]["total"] > 0


def test_keys_carry_every_step_version(monkeypatch):
    from cefsim.spec import parse_spec
    from services.artifacts import keys

    spec = parse_spec(TINY_SPEC)
    ms = keys.motion_set_key(spec)
    before = {name: fn() for name, fn in {
        "image": lambda: keys.image_key(spec, ms), "phase1": lambda: keys.phase1_key(spec, ms),
        "access": lambda: keys.access_key(spec, ms), "plan": lambda: keys.plan_key(spec, "D1"),
        "counts": lambda: keys.counts_key(spec, "D1")}.items()}
    depends = {"image": {"image", "phase1", "access", "plan", "counts"}, "phase1": {"phase1", "plan", "counts"},
               "access": {"access"}, "plan": {"plan", "counts"}, "counts": {"counts"}}
    for kind, changed in depends.items():
        with monkeypatch.context() as m:
            m.setitem(versions.STEP_VERSIONS, kind, versions.STEP_VERSIONS[kind] + 1)
            after = {"image": keys.image_key(spec, ms), "phase1": keys.phase1_key(spec, ms),
                     "access": keys.access_key(spec, ms), "plan": keys.plan_key(spec, "D1"),
                     "counts": keys.counts_key(spec, "D1")}
        assert {name for name in after if after[name] != before[name]} == changed, kind


def test_artifact_cache_keeps_at_most_its_byte_budget(unit_env, monkeypatch):
    """Decoded artifacts are kept per process within ``CEF_ARTIFACT_CACHE_BYTES`` (their
    numpy arrays counted), least recently used evicted first; one larger than the budget
    is not kept at all, and every artifact still loads from the database."""
    import numpy as np

    from services.artifacts import service as artifacts
    from services.config import get_settings

    monkeypatch.setattr(get_settings(), "artifact_cache_bytes", 3.5 * 2**20)
    artifacts._cache.clear()
    mib = lambda fill: artifacts.Array(np.full(2**20 // 8, fill, dtype=np.int64))  # 1 MiB each
    for i in range(5):
        artifacts.save(f"test/cache-{i}", mib(i))
    assert list(artifacts._cache) == ["test/cache-2", "test/cache-3", "test/cache-4"]
    assert 3 * 2**20 < artifacts.cached_bytes() <= 3.5 * 2**20  # .npy headers beside the arrays
    assert int(artifacts.load("test/cache-0", artifacts.Array).values[0]) == 0  # from the database
    assert list(artifacts._cache) == ["test/cache-3", "test/cache-4", "test/cache-0"]
    artifacts.save("test/cache-big", artifacts.Array(np.zeros(2**20, dtype=np.int64)))  # 8 MiB
    assert list(artifacts._cache) == ["test/cache-3", "test/cache-4", "test/cache-0"]
    assert artifacts.footprint(artifacts.Array(np.zeros(10, np.int32)), stored=7) == 40


def test_cached_artifact_deleted_elsewhere_is_gone_here_too(unit_env):
    """Another process (the API deleting a campaign) removed the row: the cached copy is
    not served, so the next campaign computes and stores the artifact again."""
    import numpy as np
    from sqlalchemy import delete

    from services.artifacts import service as artifacts
    from services.artifacts.models import Artifact
    from services.database import session_scope

    artifacts.save("test/deleted-elsewhere", artifacts.Array(np.arange(4)))
    assert "test/deleted-elsewhere" in artifacts._cache
    assert artifacts.load("test/deleted-elsewhere", artifacts.Array) is not None
    with session_scope() as db_session:
        db_session.execute(delete(Artifact).where(Artifact.key == "test/deleted-elsewhere"))
    assert artifacts.load("test/deleted-elsewhere", artifacts.Array) is None
    assert "test/deleted-elsewhere" not in artifacts._cache
    artifacts.save("test/deleted-elsewhere", artifacts.Array(np.arange(4)))  # stored again
    with session_scope() as db_session:
        assert artifacts.exists(db_session=db_session, key="test/deleted-elsewhere")
