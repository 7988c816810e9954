"""Resource faults: a full disk or a write error in the middle of a run.

Two ways of making writes fail:
- **injected** (``STATEMERGE_FAULT=enospc:N`` / ``eio:N``, the store's fault hook): every file
  write from the N-th on fails, for N over every write of the run;
- **a real full filesystem** (where this process may mount: root on Linux): the store on a
  tmpfs of a few hundred KiB, too small for the run, which is then grown (``remount``).

Each case checks: the run exits 1 with one line on stderr naming the error (no traceback);
nothing the store serves is corrupt and no temp directory is left behind; a rerun with the
fault gone exits 0 and ends with the bytes of an uninterrupted run.

    python -m bench.reliability.resource
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
from pathlib import Path

from bench.reliability.store_common import BASE_ARGS, OUT, Report, cli, corrupt_served, hashes

ERRORS = {"enospc": "No space left on device", "eio": "Input/output error"}


def _case(rep: Report, kind: str, store: Path, ref: dict, fault_env: dict[str, str], text: str,
          fix: callable | None = None) -> None:  # type: ignore[valid-type]
    p = cli(store, *BASE_ARGS, "-j", "1", **fault_env)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    if p.returncode == 0:
        rep.add(kind, "fit: run completed (no fault hit)")
        return
    ok_msg = p.returncode == 1 and len(lines) == 1 and text in lines[0] and "Traceback" not in p.stderr
    tmp_left = [d for d in (store / ".tmp").glob("*")] if (store / ".tmp").is_dir() else []
    bad = corrupt_served(store)
    if fix is not None:
        fix()
    q = cli(store, *BASE_ARGS, "-j", "1")
    same = q.returncode == 0 and hashes(store) == ref
    if ok_msg and not tmp_left and not bad and same:
        rep.add(kind, "one-line error, store consistent, rerun identical")
    else:
        rep.add(kind, "FAILED", {"exit": p.returncode, "stderr": p.stderr[-600:], "tmp_left": len(tmp_left),
                                 "corrupt": bad[:3], "rerun_exit": q.returncode, "rerun_identical": same})


def tmpfs_cases(rep: Report, work: Path, ref: dict, sizes_kib: list[int]) -> bool:
    mnt = work / "tiny"
    mnt.mkdir()
    for size in sizes_kib:
        try:
            subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}k", "tmpfs", str(mnt)], check=True,
                           capture_output=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            rep.notes.append(f"real full-disk cases skipped: cannot mount a tmpfs here ({exc})")
            return False
        try:
            def grow() -> None:
                subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True, capture_output=True)

            _case(rep, "tmpfs full", mnt / "store", ref, {}, ERRORS["enospc"], grow)
        finally:
            subprocess.run(["umount", str(mnt)], capture_output=True)
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.reliability.resource", description=__doc__.splitlines()[0])
    ap.add_argument("--every", type=int, default=1, help="inject at every k-th write index (default 1: all)")
    ap.add_argument("--no-tmpfs", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--budget-s", type=float, default=None, help="stop starting cases after this many seconds")
    args = ap.parse_args(argv)
    rep = Report("resource")
    work = Path(tempfile.mkdtemp(prefix="sm-res-"))
    try:
        p = cli(work / "ref", *BASE_ARGS, "-j", "1")
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        ref = hashes(work / "ref")
        n_arts = len({(s, k) for s, k, _ in ref})
        writes = len(ref) + n_arts  # every file plus each manifest
        rep.notes.append(f"run: pipeline run {' '.join(BASE_ARGS[1:])} -j 1: {n_arts} artifacts, {writes} file writes")
        import time

        over = False
        for n in range(1, writes + 1, args.every):  # both faults at each write index, so a budget cuts evenly
            for fault, text in ERRORS.items():
                if args.budget_s is not None and time.perf_counter() - rep.t0 > args.budget_s:
                    over = True
                    break
                _case(rep, f"injected {fault}", work / f"{fault}{n}", ref, {"STATEMERGE_FAULT": f"{fault}:{n}"}, text)
                shutil.rmtree(work / f"{fault}{n}", ignore_errors=True)
        if over:
            rep.notes.append(f"time budget of {args.budget_s:.0f}s reached: not every write index was tried")
        if not args.no_tmpfs:
            tmpfs_cases(rep, work, ref, [16, 64, 128, 256, 384, 512])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    path = rep.write(args.out)
    print(f"wrote {path}")
    return 1 if rep.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
