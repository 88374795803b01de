"""The Phase 1 index is built from the summaries each Phase 1 shard stores beside its
part, never by reading the parts back (GBs at paper scale); deleting the campaign
removes the summaries with the Phase 1."""

from __future__ import annotations

import copy

from sqlalchemy import select, update

from .conftest import TINY_SPEC


def _own_phase1(client, seed: int, densities=("D1",)) -> tuple[dict, dict, str]:
    """``(spec, campaign, phase1 key)`` of a finished campaign with a Phase 1 of its own."""
    from services.campaigns.models import Campaign
    from services.database import session_scope

    spec = copy.deepcopy(TINY_SPEC)
    spec["motion_set"]["seed"] = seed
    spec["environments"]["densities"] = list(densities)
    done = client.post("/v1/campaigns", json=spec).json()
    assert done["status"] == "succeeded", done
    with session_scope() as db_session:
        return spec, done, db_session.get(Campaign, done["id"]).phase1_key


def test_index_from_stored_summaries_and_deleted_with_the_phase1(client):
    from cefsim.phase1 import Phase1Index
    from services.artifacts import service as artifacts
    from services.artifacts.models import Artifact
    from services.campaigns import results
    from services.campaigns.models import Shard
    from services.campaigns.service import phase1_scope
    from services.database import session_scope

    _, done, p1_key = _own_phase1(client, 61)
    with session_scope() as db_session:
        rows = db_session.scalars(select(Shard.index).where(Shard.scope == phase1_scope(p1_key))).all()
        index_bytes = db_session.get(Artifact, p1_key).data
    assert len(rows) == 3  # SHARD_MOTIONS 32: 96 motions in three parts
    assert all(artifacts.load(results.part_summary_key(p1_key, i), Phase1Index, cache=False) is not None for i in rows)

    # Rebuild the index with every part made unreadable: the summaries alone suffice.
    with session_scope() as db_session:
        db_session.execute(update(Shard).where(Shard.scope == phase1_scope(p1_key)).values(result=b"not a part"))
        db_session.delete(db_session.get(Artifact, p1_key))
    results.index_phase1(p1_key)
    with session_scope() as db_session:
        assert db_session.get(Artifact, p1_key).data == index_bytes

    assert client.delete(f"/v1/campaigns/{done['id']}").status_code == 204
    with session_scope() as db_session:
        left = db_session.scalars(select(Artifact.key).where(Artifact.key.startswith(f"{p1_key}/"))).all()
    assert left == []



def test_parts_of_a_phase1_that_fits_are_decoded_once_per_process(client, monkeypatch):
    """A Phase 1 whose parts all fit ``CEF_PART_CACHE_BYTES`` is read from the database once
    per process (the plan, each Phase 2 shard's tally, each density's report and finalize
    read it again); a larger one is not kept at all (passes would only churn an LRU)."""
    import numpy as np

    from cefsim.spec import parse_spec
    from services.campaigns import results
    from services.config import get_settings
    from services.worker.pipeline import _inputs

    spec, _, p1_key = _own_phase1(client, 62)
    image = _inputs(parse_spec(spec))[1]
    fetched: list[int] = []
    real = results._result
    monkeypatch.setattr(results, "_result", lambda scope, i: fetched.append(i) or real(scope, i))

    results.PART_CACHE.clear()
    first = [(p.site.copy(), p.cef.copy()) for p in results.phase1_parts(p1_key, image)]
    assert fetched == [0, 1, 2] and results.PART_CACHE.held_bytes() > 0
    again = list(results.phase1_parts(p1_key, image))  # a later step of the same process
    assert fetched == [0, 1, 2]
    assert all(np.array_equal(a, p.site) and np.array_equal(c, p.cef) for (a, c), p in zip(first, again))

    whole = results.PART_CACHE.held_bytes()
    results.PART_CACHE.clear()
    monkeypatch.setattr(get_settings(), "part_cache_bytes", whole - 16)  # the parts do not all fit
    fetched.clear()
    for _ in range(2):
        list(results.phase1_parts(p1_key, image))
    assert fetched == [0, 1, 2, 0, 1, 2] and results.PART_CACHE.held_bytes() == 0


def test_large_shard_results_live_in_the_file_store_and_go_with_the_campaign(client, monkeypatch):
    """A shard result above ``CEF_INLINE_FILE_BYTES`` is written to the file store (row:
    ``result`` NULL, ``result_path``, ``result_size``) and read from there by every later
    step — the report is the in-process one, byte for byte; the owner's stored bytes count
    it; deleting the campaign removes the files with the rows. Artifacts above it (the
    image, the motion set, the environments...) live there too, streamed in and out."""
    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec
    from services.artifacts import service as artifacts
    from services.artifacts.models import Artifact
    from services.campaigns import results
    from services.campaigns.models import Campaign, Shard
    from services.campaigns.service import phase1_scope, stored_bytes
    from services.config import get_settings
    from services.database import session_scope

    monkeypatch.setattr(get_settings(), "inline_file_bytes", 2048)
    results.PART_CACHE.clear()
    spec, done, p1_key = _own_phase1(client, 63, TINY_SPEC["environments"]["densities"])
    assert client.get(f"/v1/campaigns/{done['id']}/files/report.json").content == report_json_bytes(
        run_campaign(parse_spec(spec))[0])
    root = get_settings().files_root
    with session_scope() as db_session:
        rows = db_session.execute(select(Shard.kind, Shard.result, Shard.result_path, Shard.result_size).where(
            (Shard.campaign_id == done["id"]) | (Shard.scope == phase1_scope(p1_key)))).all()
        owner = db_session.get(Campaign, done["id"]).owner_id
        charged = stored_bytes(db_session=db_session, owner_id=owner)
        blobs = db_session.execute(select(Artifact.key, Artifact.kind, Artifact.data, Artifact.path, Artifact.size)).all()
    stored = [(kind, path, size) for kind, result, path, size in rows if path is not None]
    assert {kind for kind, _, _ in stored} >= {"phase1"}
    assert all(result is None for _, result, path, _ in rows if path is not None)
    assert all((root / path).stat().st_size == size > 2048 for _, path, size in stored)
    assert charged >= sum(size for _, _, size in stored)

    in_store = [(key, kind, path, size) for key, kind, data, path, size in blobs if path is not None]
    assert {kind for _, kind, _, _ in in_store} >= {"Image", "MotionSet"}  # this motion set's own (seed 63)
    assert all(data is None for _, _, data, path, _ in blobs if path is not None)
    assert all(path == artifacts.artifact_path(key) and (root / path).stat().st_size == size > 2048
               for key, _, path, size in in_store)
    assert all(size <= 2048 for key, _, data, path, size in blobs if path is None and key.startswith(p1_key))

    assert client.delete(f"/v1/campaigns/{done['id']}").status_code == 204
    assert not any((root / path).exists() for _, path, _ in stored)
    assert not any((root / artifacts.artifact_path(key)).exists() for key, kind, _, _ in in_store
                   if kind in ("Image", "MotionSet"))  # no other campaign used them


def test_large_artifact_round_trip_and_a_lost_file_is_stored_again(client, monkeypatch):
    """Above ``CEF_INLINE_FILE_BYTES`` an artifact is a file named by its key's hash (row:
    ``data`` NULL); it reads back equal, streamed kinds array by array; a row whose file
    is gone (a wiped store) reads as not stored, and saving it again writes the file back."""
    import numpy as np

    from cefsim.campaign import EnvironmentSet
    from services.artifacts import service as artifacts
    from services.artifacts.models import Artifact
    from services.config import get_settings
    from services.database import session_scope

    monkeypatch.setattr(get_settings(), "inline_file_bytes", 2048)
    rng = np.random.default_rng(5)
    envs = EnvironmentSet(robot="jaco2", grid=16, label="D1", target_percent=1.0, density_percent=1.0, seed=9,
                          obstacle_indptr=np.array([0, 3000], np.int64),
                          obstacle_voxels=np.sort(rng.choice(16**3, 3000, replace=False)).astype(np.int32))
    small = artifacts.Json({"a": 1})
    for key, obj in (("test-artifact/envs", envs), ("test-artifact/small", small)):
        artifacts.save(key, obj, cache=False)
    with session_scope() as db_session:
        rows = {r.key: r for r in db_session.query(Artifact).filter(Artifact.key.startswith("test-artifact/"))}
        big, little = rows["test-artifact/envs"], rows["test-artifact/small"]
        assert big.data is None and big.path == artifacts.artifact_path("test-artifact/envs")
        assert little.path is None and little.data == small.to_bytes()
    file = get_settings().files_root / big.path
    assert file.read_bytes() == envs.to_bytes() and big.size == file.stat().st_size
    back = artifacts.load("test-artifact/envs", EnvironmentSet, cache=False)
    assert back.to_bytes() == envs.to_bytes()
    file.unlink()
    assert artifacts.load("test-artifact/envs", EnvironmentSet, cache=False) is None
    artifacts.save("test-artifact/envs", envs, cache=False)
    assert file.read_bytes() == envs.to_bytes()
