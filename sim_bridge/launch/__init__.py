"""Start the bundled vehicle and the companion, fly a mission, show the results, write a run folder.

``adrc-sitl launch [--mission NAME|FILE] [--controller ...] [--profile paper|realistic]
[--realtime] [--json] [--instance N] [--gcs-url URL|none] [--after-takeover wait|stop]``
resolves its inputs once into a run plan (:mod:`sim_bridge.launch.plan`),
runs ``adrc-sitl vehicle`` and ``adrc-sitl companion`` as two OS processes linked by MAVLink 2
over UDP on 127.0.0.1 (forked from launch, or fresh interpreters with ``ADRC_SITL_SPAWN=exec``),
both reading that plan (:mod:`sim_bridge.launch.processes`), streams a
one-line live status, prints the results table (IAE of eq. (49) per axis beside the paper's
Tables 2-4 where the mission is one of its experiments, peak error, time in offboard) and
writes ``runs/<timestamp>-<mission>/`` (:mod:`sim_bridge.launch.report`): ``plan.yaml``,
``mission.yaml`` (the mission file as given), ``vehicle.tlog`` and ``companion.tlog`` (both
sides' MAVLink traffic), ``flight.csv``, ``truth.csv``, PNG plots, both processes' logs and
``summary.json``.  With no arguments it flies the paper's circle experiment in lockstep.

A mission that is one of the paper's experiments gives the vehicle its conditions (initial
state, noise, perturbation, disturbance, seed), and both loops use the same law, as in the
paper's comparisons.

Beside a ground station.  The vehicle flies as system id N+1 (``--instance N``) and sends its
ground-station link to ``--gcs-url`` (default 127.0.0.1:14550, from PX4 SITL's local port
18570+N, so a second launch of the same instance is refused with the reason; give each launch
beside one ground station its own instance), or to nobody (``--gcs-url none``); the start
line names both.  When a ground station (or a failsafe) takes the vehicle over - out of OFFBOARD,
or disarmed - the companion stops (exit 4); with ``--after-takeover wait`` (the default at a
terminal: stdin and stderr) the vehicle keeps running, in the ground station's hands, until Ctrl-C or SIGTERM
(or an explicit ``--timeout``), then launch ends it and writes the run folder; the exit code
stays 4 and the summary says the mission was not completed and how long the vehicle was kept
(``after_takeover``).  ``stop`` (the default otherwise, for scripts and CI) ends it at once.

Exit codes: 0 completed; the companion's own code when it ended the flight (1 failed,
3 feedback lost, 4 taken over, 5 refused); 2 bad input or the vehicle would not start;
6 the vehicle process ended during the flight; 7 the companion process crashed or was
killed; 124 timeout; 130 interrupted.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

from companion.control.params import CONTROLLER_KINDS
from companion.runfolder import atomic_write_text, dumps, make_run_dir, write_json
from sim_bridge.config import PROFILES
from sim_bridge.launch.plan import AFTER_TAKEOVER, RunPlan, plan_from_args
from sim_bridge.launch.processes import (EXIT_COMPANION_DIED, EXIT_TIMEOUT, EXIT_VEHICLE_DIED, LiveStatus, RunFiles,
                                         fly, spawn_mode)
from sim_bridge.launch.report import LAUNCH_EXIT_CODES, format_table, plots, summarize

__all__ = ["add_arguments", "run", "launch", "plan_from_args", "RunPlan", "format_table", "LAUNCH_EXIT_CODES",
           "EXIT_VEHICLE_DIED", "EXIT_COMPANION_DIED", "EXIT_TIMEOUT"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", default="circle", metavar="NAME|FILE",
                   help="a shipped mission (setpoint, disturbance, circle, square) or a mission .yaml "
                        "(default: circle, the paper's Table 4 experiment)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="control law (default: the mission's)")
    p.add_argument("--params", metavar="PARAMS.yaml",
                   help="controller parameter file (e.g. from 'tune auto'; partial: applied over the mission's)")
    p.add_argument("--profile", choices=PROFILES, help="vehicle profile (default: the mission's)")
    p.add_argument("--realtime", action="store_true", help="pace by the wall clock instead of lockstep")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout instead of the table")
    p.add_argument("--out", default="runs", metavar="DIR", help="root of the run folders (default: ./runs)")
    p.add_argument("--gcs-url", default="udpout:127.0.0.1:14550", metavar="URL|none",
                   help="the vehicle's ground-station link: udpout:HOST:PORT (default: udpout:127.0.0.1:14550, "
                        "where QGC listens, sent from local port 18570+N as PX4 SITL instance N), "
                        "udpin:HOST:PORT (listen there), or none (no traffic: the vehicle listens on a free "
                        "loopback port, shown in the READY line, and answers only a ground station that "
                        "connects there)")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="vehicle instance: system id N+1 (default 0); several launches beside one ground "
                        "station need distinct instances")
    p.add_argument("--after-takeover", choices=AFTER_TAKEOVER, default=None,
                   help="when a ground station (or a failsafe) takes the vehicle over, the companion stops "
                        "(exit 4); wait: the vehicle keeps running until Ctrl-C or SIGTERM (or an explicit "
                        "--timeout); stop: launch ends it at once (default: wait when stdin and stderr are a "
                        "terminal, stop otherwise)")
    p.add_argument("--seed", type=int, help="seed of the measurement noise, the wind's turbulence and the estimator's "
                                             "errors, each drawn from its own stream of it (default: the experiment's "
                                             "and the mission's)")
    p.add_argument("--vehicle-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a vehicle parameter (PX4 name) at start, e.g. COM_OF_LOSS_T=0.5 (repeatable)")
    p.add_argument("--timeout", type=float, metavar="S", help="wall-clock limit for the whole run")
    p.add_argument("--feedback-timeout", type=float, default=None, metavar="S",
                   help="companion: seconds without state before it stops streaming")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    sign = p.add_mutually_exclusive_group()
    sign.add_argument("--signing-key", metavar="KEY",
                      help="MAVLink 2 signing key file for both links (default: a new key per run, signing.key in "
                           "the run folder; a ground station must sign with it to command the vehicle)")
    sign.add_argument("--no-signing", action="store_true",
                      help="no message signing: anyone who can reach the ports can command the vehicle")


def ground_station(plan: RunPlan, kept: dict | None) -> dict:
    """The summary's account of the run beside a ground station: the vehicle's system id, its link, and what
    followed a take-over (null: none, or the vehicle ended with the companion)."""
    return {"system_id": plan.instance + 1, "gcs_url": plan.gcs_url,
            "after_takeover": {"policy": plan.after_takeover, "kept": kept}}


def launch(plan: RunPlan, run_dir: pathlib.Path, err=sys.stderr) -> dict:
    """Fly ``plan`` into ``run_dir``; returns the summary (also written as summary.json)."""
    t_launch = time.time()
    files = RunFiles()
    plan.write(run_dir)
    atomic_write_text(run_dir / files.mission, plan.mission_file.read_text())
    status = LiveStatus(err)
    out = fly(plan, run_dir, files, status)
    summary, rows, truth = summarize(plan, run_dir, files, out, t_launch, time.time())
    summary.update(ground_station(plan, out.kept))
    if out.kept is not None:
        summary["outcome"] += (f"; then the vehicle was kept running {out.kept['seconds']:.1f} s in "
                               f"{out.kept['mode']}, until {out.kept['ended_by']}")
    if plan.plots and rows:
        summary["plots"] = plots(rows, run_dir, plan, err, truth)
    write_json(run_dir / files.summary, summary)
    return summary


def run(args) -> int:
    # Every input validated before anything is started or written.  A person at a terminal (stdin and stderr)
    # sees the line after a take-over and can end the wait; anything else (a script, CI, a pipe) never waits.
    plan = plan_from_args(args, interactive=all(f is not None and f.isatty() for f in (sys.stdin, sys.stderr)))
    spawn_mode()                        # ADRC_SITL_SPAWN checked before anything is written
    run_dir = make_run_dir(plan.out, plan.mission.name)
    summary = launch(plan, run_dir)
    print(dumps(summary, indent=2) if plan.json else format_table(summary))
    return int(summary["exit_code"])
