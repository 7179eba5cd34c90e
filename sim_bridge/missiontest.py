"""Scripted mission tests: ``adrc-sitl test PATH... [--jobs K] [--junit FILE] [--json]``.

Every mission file given (or every ``*.yaml`` of a folder given) is one test case, flown in lockstep as
``adrc-sitl launch`` flies it (:func:`sim_bridge.launch.launch`: the vehicle and the companion as two processes
over MAVLink, the mission's acceptance criteria judged by the companion), K cases at once, each on an instance
of its own (system id, ports).  As PX4's ``mavsdk_tests`` runner does, the cases' inputs are all resolved
before the first one flies (bad input: one line, exit 2, nothing flown), a table row is printed as each case
ends, each case keeps its run folder (``<out>/<time>-test/<nn>-<mission>/``, ``launch.log`` beside the
processes' logs), and ``--junit FILE`` writes a JUnit XML report (one ``testcase`` per mission; a failed
criterion, or the launch's outcome, and the tail of both processes' logs in its ``failure``) that Jenkins,
GitLab and GitHub read.

Exit codes: 0 every case passed; 1 a case failed (a criterion, or a flight that did not complete); 2 bad input;
130 interrupted (Ctrl-C: no case starts any more, the running ones are ended by PID).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field, replace

from companion.acceptance import failed_criteria
from companion.cli import UsageError
from companion.control.params import CONTROLLER_KINDS
from companion.runfolder import check_writable, dumps, make_run_dir, write_json
from sim_bridge.config import PROFILES
from sim_bridge.launch.processes import PID_EVENT, preload, spawn_mode

__all__ = ["add_arguments", "run", "CaseResult", "mission_files", "case_plan", "case_failures", "case_passed", "junit_xml",
           "run_cases"]

LOG_TAIL = 20          # lines of each process's log in a JUnit failure


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="mission files, or folders whose *.yaml files are missions (each one test case)")
    p.add_argument("--jobs", type=int, default=1, metavar="K", help="cases flown at once (default 1)")
    p.add_argument("--junit", metavar="FILE", help="write a JUnit XML report there")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="control law of every case (default: each "
                                                                  "mission's)")
    p.add_argument("--profile", choices=PROFILES, help="vehicle profile of every case (default: each mission's)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object instead of the table")
    p.add_argument("--out", default="runs", metavar="DIR", help="root of the run folders (default: ./runs)")
    p.add_argument("--timeout", type=float, metavar="S", help="wall-clock limit of each case (default: launch's)")


def mission_files(paths) -> list[pathlib.Path]:
    """The mission files of ``paths`` in order (a folder: its ``*.yaml``, sorted); a path that is neither, or a
    folder without missions, is a UsageError."""
    files: list[pathlib.Path] = []
    for raw in paths:
        p = pathlib.Path(raw)
        if p.is_dir():
            found = sorted(q for q in p.glob("*.yaml") if q.is_file())
            if not found:
                raise UsageError(f"{raw}: no *.yaml mission files in this folder")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise UsageError(f"{raw}: no such file or folder")
    return files


def case_failures(summary: dict) -> list[str]:
    """What a case missed: each failed criterion (companion.acceptance.failed_criteria), then the segments not
    flown."""
    segs = summary.get("segments") or []
    return failed_criteria(segs) + [f"segment {s.get('segment')}/{len(segs)} {s.get('type')}: not flown"
                                    for s in segs if s.get("flown") is False]


def case_passed(exit_code: int, summary: dict, failures: list) -> bool:
    """The mission completed (exit 0) and every acceptance criterion held."""
    return exit_code == 0 and bool(summary.get("completed")) and not failures


@dataclass
class CaseResult:
    index: int
    file: str
    name: str
    passed: bool
    exit_code: int
    outcome: str
    failed: list = field(default_factory=list)
    iae: dict | None = None
    wall_s: float = 0.0
    run_dir: str = ""
    log_tail: str = ""

    @property
    def reason(self) -> str:
        """What a reader needs first: the failed criterion, or the launch's outcome."""
        return "; ".join(self.failed) if self.failed else self.outcome

    def as_dict(self) -> dict:
        return {"file": self.file, "name": self.name, "passed": self.passed, "exit_code": self.exit_code,
                "outcome": self.outcome, "failed": self.failed, "iae": self.iae, "wall_s": self.wall_s,
                "run_dir": self.run_dir}


def _tail(path: pathlib.Path, n: int = LOG_TAIL) -> str:
    """The last ``n`` lines a person reads of a process log (the machine lines STATUS and RESULT left out)."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join([ln for ln in lines if not ln.startswith(("[out] STATUS ", "[out] RESULT "))][-n:])


def case_plan(file: pathlib.Path, args):
    """The case's run plan, resolved as ``launch`` resolves its arguments (every input checked)."""
    from sim_bridge import launch as launch_cmd
    p = argparse.ArgumentParser(add_help=False)
    launch_cmd.add_arguments(p)
    argv = ["--mission", str(file), "--gcs-url", "none", "--no-plots", "--json", "--after-takeover", "stop"]
    if args.controller:
        argv += ["--controller", args.controller]
    if args.profile:
        argv += ["--profile", args.profile]
    if args.timeout is not None:
        argv += ["--timeout", str(args.timeout)]
    return launch_cmd.plan_from_args(p.parse_args(argv))


class _CaseLog:
    """A case's ``launch.log`` as the launch's status stream, noting the PIDs it starts (to end them on Ctrl-C)."""

    def __init__(self, f, pids: set):
        self.f, self.pids = f, pids

    def write(self, text: str) -> int:
        for m in PID_EVENT.finditer(text):
            self.pids.add(int(m.group(2)))
        return self.f.write(text)

    def flush(self) -> None:
        self.f.flush()

    def isatty(self) -> bool:
        return False


def _fly(index: int, file: pathlib.Path, plan, root: pathlib.Path, pids: set) -> CaseResult:
    from sim_bridge.launch import launch
    run_dir = root / f"{index + 1:02d}-{plan.mission.name}"
    run_dir.mkdir(parents=True)
    t0 = time.monotonic()
    with open(run_dir / "launch.log", "w", buffering=1) as log:
        summary = launch(plan, run_dir, err=_CaseLog(log, pids))
    wall = time.monotonic() - t0
    code = int(summary["exit_code"])
    failed = case_failures(summary)
    passed = case_passed(code, summary, failed)
    tail = ""
    if not passed:
        tail = "\n".join(f"--- {name} (last {LOG_TAIL} lines)\n{_tail(run_dir / name)}"
                         for name in ("companion.log", "vehicle.log"))
    return CaseResult(index, str(file), plan.mission.name, passed, code, summary.get("outcome", ""), failed,
                      summary.get("iae"), wall, str(run_dir), tail)


def _row(r: CaseResult) -> str:
    iae = r.iae or {}
    cells = " ".join(f"{iae.get(a, float('nan')):7.4f}" for a in ("x", "y", "z", "psi"))
    return f"{'PASS' if r.passed else 'FAIL':4s}  {r.name:24.24s} {cells}  {r.wall_s:6.2f}  {'' if r.passed else r.reason}"


HEADER = f"{'':4s}  {'mission':24s} {'IAE x':>7s} {'IAE y':>7s} {'IAE z':>7s} {'IAE psi':>7s}  {'wall s':>6s}  failed"


def run_cases(files, plans, jobs: int, root: pathlib.Path, on_done=None) -> list[CaseResult]:
    """Fly every plan (``jobs`` at once, each on an instance no other running case holds); ``on_done(result)`` as
    each ends."""
    jobs = min(jobs, len(files))
    results: list[CaseResult | None] = [None] * len(files)
    lock = threading.Lock()
    slots = list(range(jobs))          # free instances: a case flies on one no other running case holds

    pids: set = set()                  # every process the cases started (ended on Ctrl-C)

    def one(i: int) -> CaseResult:
        with lock:
            slot = slots.pop(0)
        try:
            return _fly(i, files[i], replace(plans[i], instance=slot), root, pids)
        finally:
            with lock:
                slots.append(slot)

    pool = ThreadPoolExecutor(jobs)
    futures = {pool.submit(one, i): i for i in range(len(files))}
    try:
        for fut in as_completed(futures):
            r = fut.result()
            results[r.index] = r
            if on_done is not None:
                on_done(r)
    except KeyboardInterrupt:
        # The children run in sessions of their own (a terminal's Ctrl-C does not reach them): no case starts
        # any more, the running ones are ended by PID (each launch then tears its run down and writes its folder).
        for fut in futures:
            fut.cancel()
        for pid in list(pids):
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        pool.shutdown(wait=True)
        raise
    pool.shutdown(wait=True)
    return [r for r in results if r is not None]


def junit_xml(results, name: str = "adrc-sitl test", wall_s: float = 0.0) -> str:
    """JUnit XML (the schema Jenkins, GitLab and GitHub read): one ``testcase`` per mission."""
    import xml.etree.ElementTree as ET
    failures = sum(not r.passed for r in results)
    suites = ET.Element("testsuites", name=name, tests=str(len(results)), failures=str(failures), errors="0",
                        time=f"{wall_s:.3f}")
    suite = ET.SubElement(suites, "testsuite", name=name, tests=str(len(results)), failures=str(failures),
                          errors="0", skipped="0", time=f"{wall_s:.3f}")
    for r in results:
        case = ET.SubElement(suite, "testcase", classname="missions", name=r.name, file=r.file,
                             time=f"{r.wall_s:.3f}")
        if not r.passed:
            f = ET.SubElement(case, "failure", message=r.reason,
                              type="criterion" if r.failed else f"exit {r.exit_code}")
            f.text = f"{r.reason}\nexit {r.exit_code}: {r.outcome}\nrun folder {r.run_dir}\n{r.log_tail}"
        out = ET.SubElement(case, "system-out")
        out.text = f"run folder {r.run_dir}"
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"


def run(args) -> int:
    if args.jobs < 1:
        raise UsageError(f"--jobs: value {args.jobs} out of range; allowed >= 1")
    files = mission_files(args.paths)
    if args.junit:
        check_writable("--junit", args.junit)
    plans = [case_plan(f, args) for f in files]          # every case's inputs checked before the first flies
    if spawn_mode() == "fork" and min(args.jobs, len(files)) > 1:
        preload()                                       # the cases' threads fork: nothing half-imported then
    root = make_run_dir(pathlib.Path(args.out), "test")
    t0 = time.monotonic()
    show = not args.json
    if show:
        print(f"adrc-sitl test: {len(files)} missions, {min(args.jobs, len(files))} at once, run folder {root}",
              file=sys.stderr)
        print(HEADER)

    def done(r: CaseResult) -> None:
        if show:
            print(_row(r), flush=True)

    try:
        results = run_cases(files, plans, args.jobs, root, done)
    except KeyboardInterrupt:
        print(f"adrc-sitl test: interrupted; the cases that ended are in {root}", file=sys.stderr)
        return 130
    wall = time.monotonic() - t0
    passed = sum(r.passed for r in results)
    doc = {"cases": [r.as_dict() for r in results], "passed": passed, "failed": len(results) - passed,
           "wall_s": wall, "cases_wall_s": sum(r.wall_s for r in results), "jobs": min(args.jobs, len(files)),
           "run_dir": str(root)}
    write_json(root / "results.json", doc)
    if args.junit:
        pathlib.Path(args.junit).write_text(junit_xml(results, wall_s=wall))
    if args.json:
        print(dumps(doc, indent=2))
    else:
        print(f"{passed}/{len(results)} passed in {wall:.1f} s wall (cases' sum {doc['cases_wall_s']:.1f} s); "
              f"results {root / 'results.json'}" + (f", JUnit {args.junit}" if args.junit else ""))
    return 0 if passed == len(results) else 1
