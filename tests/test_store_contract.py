"""The store contract, run against every backend: a local directory and S3 (a real moto server).

Whatever the backend: a published artifact is served only complete (sizes checked on lookup,
sha256 checked on read and by verify); a failed write publishes nothing; of concurrent
writers of one key exactly one wins and the others get its artifact; a replacement (--force)
swaps the artifact whole, and a replacement based on a stale view loses; the per-key lock
excludes; leftovers of killed writers are never served and are cleaned.
"""

from __future__ import annotations

import errno
import hashlib
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from moto_s3 import new_bucket, s3_server  # noqa: F401  (fixture)

from statemerge.pipeline import StoreError
from statemerge.pipeline import store as store_mod
from statemerge.pipeline.store import CorruptArtifact, Store, open_store, read_verified

KEY = "ab" * 32
STAGE = "st"


@pytest.fixture(params=["local", "s3"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Store]:
    if request.param == "local":
        yield open_store(tmp_path / "store")
    else:
        endpoint = request.getfixturevalue("s3_server")
        yield open_store(f"s3://{new_bucket(endpoint)}/prefix")


def _files(payload: bytes) -> dict:
    return {"out": ("out.bin", payload, {"type": "bin"}), "aux": ("aux.json", b"{}", {})}


def _tamper(store: Store, art, output: str, data: bytes) -> None:
    name = art.info(output)["name"]
    if isinstance(art.path, Path):
        (art.path / name).write_bytes(data)
    else:
        store.fs.pipe_file(store._p(art.stage, art.key, name), data)  # type: ignore[attr-defined]


def test_publish_get_roundtrip_with_hashes(store: Store) -> None:
    assert store.get(STAGE, KEY) is None
    art = store.publish(STAGE, KEY, _files(b"hello"), {"params": {"a": 1}})
    got = store.get(STAGE, KEY)
    assert got is not None and got.key == KEY and got.manifest["params"] == {"a": 1}
    info = got.info("out")
    assert info["bytes"] == 5 and info["sha256"] == hashlib.sha256(b"hello").hexdigest()
    assert got.publish_id == art.publish_id
    assert read_verified(store, got, "out") == b"hello"
    assert got.file("out").read_bytes() == b"hello"  # a local path, downloaded for an object store
    assert store.verify(got) == []
    assert [a.key for a in store.iter_artifacts()] == [KEY] and [a.key for a in store.find("abab")] == [KEY]


def test_changed_bytes_are_never_served(store: Store) -> None:
    art = store.publish(STAGE, KEY, _files(b"hello"), {})
    _tamper(store, art, "out", b"jello")  # same size: only the hash shows it
    same = store.get(STAGE, KEY)
    assert same is not None and store.verify(same) == ["out: sha256 mismatch"]
    with pytest.raises(CorruptArtifact, match=r"st/abababababab .* output 'out' is corrupt"):
        read_verified(store, same, "out")
    _tamper(store, art, "out", b"hell")  # truncated: the lookup itself refuses it
    assert store.get(STAGE, KEY) is None
    assert [a.key for a in store.iter_artifacts(broken=True)] == [KEY]  # verify still sees it


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO])
def test_write_error_publishes_nothing(store: Store, monkeypatch: pytest.MonkeyPatch, code: int) -> None:
    def full(path: str, data: bytes) -> None:
        if path.endswith("aux.json"):
            raise OSError(code, os.strerror(code), path)

    monkeypatch.setattr(store_mod, "write_hook", full)
    with pytest.raises(StoreError) as ei:
        store.publish(STAGE, KEY, _files(b"hello"), {})
    msg = str(ei.value)
    assert "\n" not in msg and os.strerror(code) in msg and "nothing was published" in msg and "st/abababababab" in msg
    assert store.get(STAGE, KEY) is None and list(store.iter_artifacts(broken=True)) == []
    monkeypatch.setattr(store_mod, "write_hook", None)
    store.clean_tmp()
    assert store.publish(STAGE, KEY, _files(b"hello"), {}) is not None and store.get(STAGE, KEY) is not None


def test_concurrent_writers_one_wins(store: Store) -> None:
    n = 6
    results: list = [None] * n
    barrier = threading.Barrier(n)

    def writer(i: int) -> None:
        barrier.wait()
        results[i] = store.publish(STAGE, KEY, _files(f"payload-{i}".encode()), {"writer": i})

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    final = store.get(STAGE, KEY)
    assert final is not None and store.verify(final) == []
    winner = final.manifest["writer"]
    assert read_verified(store, final, "out") == f"payload-{winner}".encode()
    # every writer got an artifact, and the winner's bytes are what is served
    assert all(r is not None for r in results)
    assert {r.publish_id for r in results if r.manifest["writer"] != winner} <= {final.publish_id}


def test_replace_swaps_whole_and_stale_replace_loses(store: Store) -> None:
    old = store.publish(STAGE, KEY, _files(b"v1"), {"v": 1})
    new = store.publish(STAGE, KEY, _files(b"v2"), {"v": 2}, replace=old)
    cur = store.get(STAGE, KEY)
    assert cur is not None and cur.manifest["v"] == 2 and cur.publish_id == new.publish_id != old.publish_id
    assert read_verified(store, cur, "out") == b"v2"
    # a second forced run that saw v1 finds it replaced already: it gets v2, not a third version
    late = store.publish(STAGE, KEY, _files(b"v3"), {"v": 3}, replace=old)
    assert late.publish_id == new.publish_id and store.get(STAGE, KEY).manifest["v"] == 2
    # without replace, an existing artifact is kept (another writer won)
    again = store.publish(STAGE, KEY, _files(b"v4"), {"v": 4})
    assert again.publish_id == new.publish_id


def test_lock_excludes(store: Store) -> None:
    inside = [0]
    peak = [0]

    def worker() -> None:
        for _ in range(3):
            with store.lock(KEY):
                inside[0] += 1
                peak[0] = max(peak[0], inside[0])
                time.sleep(0.01)
                inside[0] -= 1

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert peak[0] == 1


def test_remove_and_clean(store: Store) -> None:
    art = store.publish(STAGE, KEY, _files(b"x"), {})
    store.remove(art)
    assert store.get(STAGE, KEY) is None and list(store.iter_artifacts(broken=True)) == []
    store.clean_tmp()


def test_killed_writer_leftovers_are_not_served(store: Store, tmp_path: Path) -> None:
    """What a writer killed before its manifest leaves (a temp dir / an unreferenced w- prefix)."""
    if isinstance(store.root, Path):
        left = store.root / ".tmp" / f"{KEY}.999999.deadbeef"
        left.mkdir(parents=True)
        (left / "out.bin").write_bytes(b"partial")
    else:
        store.fs.pipe_file(store._p(STAGE, KEY, "w-dead", "out.bin"), b"partial")  # type: ignore[attr-defined]
    assert store.get(STAGE, KEY) is None and list(store.iter_artifacts(broken=True)) == []
    assert store.clean_tmp() == 1
    art = store.publish(STAGE, KEY, _files(b"whole"), {})
    assert store.get(STAGE, KEY) is not None and read_verified(store, art, "out") == b"whole"


def test_s3_stale_lease_of_dead_process_is_taken_over(s3_server: str) -> None:  # noqa: F811
    import json

    store = open_store(f"s3://{new_bucket(s3_server)}/p")
    lease = store._p(".locks", f"{KEY}.lock")  # type: ignore[attr-defined]
    from statemerge.pipeline.objectstore import _HOST

    store.fs.pipe_file(lease, json.dumps({"owner": "x", "host": _HOST, "pid": 999999,  # type: ignore[attr-defined]
                                          "expires": time.time() + 3600}).encode())
    t0 = time.time()
    with store.lock(KEY):
        pass
    assert time.time() - t0 < 5
