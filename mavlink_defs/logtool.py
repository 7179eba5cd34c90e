"""Decode telemetry logs (a .tlog or a run folder's *.tlog) with the project's dialect: summary, CSV or JSON Lines.

``adrc-sitl log PATH [--types T,...] [--format table|csv|json] [--time wall|sim] [--out FILE|DIR]``
reads PATH, a .tlog file or a folder (a run folder of ``adrc-sitl launch`` holds ``companion.tlog`` and
``vehicle.tlog``: every ``*.tlog`` in it is read, in name order, and each row names its ``source_file``).
The records are those of pymavlink's ``mavutil.mavlogfile`` (an 8-byte time stamp, then one MAVLink
frame), read by :func:`mavlink_defs.tlog.read_tlog` and decoded with :mod:`mavlink_defs.dialect`, so the
project's ``ADRC_ESO_STATE`` is decoded by name (``mavlogdump.py`` shows it as ``UNKNOWN_54000``).

* ``--types ADRC_ESO_STATE,odometry``: only these messages (names of the dialect, any case); default all.
* ``--format table`` (the default on a terminal): per file and type the count, first and last time
  stamp and the rate; with ``--types``, the rows too.
* ``--format csv``: like ``mavlogdump.py --format csv``, one message type per output, columns
  ``timestamp_us,source_file`` and the fields in the dialect's order, an array field one column per
  element (``q_0 .. q_3``), a char field as text.  Several types (or all) need ``--out DIR``: one
  ``<TYPE>.csv`` per type there.
* ``--format json``: JSON Lines, one object per message with ``mavpackettype``, ``timestamp_us``,
  ``source_file`` and the fields (arrays as lists, NaN and Inf as null).

Without ``--format``: table on a terminal, json on a pipe; with ``--out``, csv for a folder or a
``.csv`` file, table for a ``.txt`` file, json otherwise.

Time stamps (``timestamp_us``): ``--time wall`` (default) is the record's stamp, the Unix time in us at
which the frame was sent or received (:mod:`mavlink_defs.tlog`).  In lockstep the vehicle's clock is the
simulation's, not the wall clock: ``--time sim`` gives the message's own ``time_usec`` or
``time_boot_ms`` * 1000 (as its sender wrote it), and for a message without either the last such
time seen before it in the same file (empty, or null, before the first).

Output goes to stdout or ``--out``; files are written whole (a temporary file beside each, renamed when
everything is decoded), so a failed run leaves nothing.  A record cut short at the end of a file (a
log of a process that was killed) is one warning; what is whole is decoded.  ``read_tlog`` decodes
through the inbound gate (:mod:`mavlink_defs.gate`) without its value checks (a log keeps NaN
fields), so the frames it refuses (an unknown id, a bad checksum) are left out and counted in that
warning too, in bytes.  A file with no whole record is not a tlog: an error.  The wire package imports
neither the companion nor the simulator, so this command reports bad input itself in the dispatcher's
form: one line ``adrc-sitl log: error: ...`` on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import csv
import difflib
import json
import math
import os
import pathlib
import sys
import tempfile

from mavlink_defs import dialect, tlog
from mavlink_defs.tlog import read_tlog

__all__ = ["Layout", "LogError", "add_arguments", "main", "records", "run", "tlog_files"]

EXIT_OK, EXIT_USAGE = 0, 2
FORMATS = ("table", "csv", "json")
_TIME_FIELDS = (("time_usec", 1), ("time_boot_ms", 1000))


class LogError(Exception):
    """Bad input (a path, a type name, an output): one line on stderr, exit code 2."""


def _warn(text: str) -> None:
    print(f"adrc-sitl log: warning: {text}", file=sys.stderr)


# ----------------------------------------------------------------------------- messages

class Layout:
    """The columns of one message type: its fields in the dialect's order, an array one column per element."""

    def __init__(self, cls):
        self.name = cls.msgname
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        self.fields = [(n, lengths[n], t == "char") for n, t in zip(cls.fieldnames, cls.fieldtypes)]

    @property
    def columns(self) -> list[str]:
        out = []
        for name, length, text in self.fields:
            out += [name] if text or not length else [f"{name}_{i}" for i in range(length)]
        return out

    def record(self, msg) -> dict:
        """Field -> value: arrays as lists, char fields as text."""
        out = {}
        for name, length, text in self.fields:
            v = getattr(msg, name)
            if text:
                v = (v.decode("utf-8", "replace") if isinstance(v, (bytes, bytearray)) else str(v)).rstrip("\x00")
            elif length:
                v = list(v)
            out[name] = v
        return out

    def flat(self, msg) -> list:
        """The values in the order of :attr:`columns`."""
        out = []
        for v in self.record(msg).values():
            out += v if isinstance(v, list) else [v]
        return out


def _classes(mod) -> dict:
    return {cls.msgname: cls for cls in mod.mavlink_map.values()}


def parse_types(text: str | None, classes: dict) -> list[str] | None:
    """The message names of ``--types`` (any case), or None for all; an unknown name is a LogError."""
    if text is None:
        return None
    names = [t.strip().upper() for t in text.split(",") if t.strip()]
    if not names:
        raise LogError(f"--types {text!r}: no message name given")
    for name in names:
        if name not in classes:
            near = difflib.get_close_matches(name, classes, n=3)
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            raise LogError(f"--types {name}: no such message in the {dialect.DIALECT_NAME} dialect{hint}")
    return list(dict.fromkeys(names))


# ----------------------------------------------------------------------------- input

def tlog_files(path) -> list[pathlib.Path]:
    """PATH itself, or every ``*.tlog`` of the folder PATH in name order."""
    p = pathlib.Path(path)
    if p.is_dir():
        files = sorted(q for q in p.glob("*.tlog") if q.is_file())
        if not files:
            raise LogError(f"{path}: no .tlog file in this folder")
        return files
    if not p.exists():
        raise LogError(f"{path}: no such file or folder")
    return [p]


def _check(path: pathlib.Path) -> None:
    """A readable file whose first record decodes (an empty file passes)."""
    try:
        size = path.stat().st_size
        first = next(iter(read_tlog(path)), None)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size and first is None:
        raise LogError(f"{path}: not a MAVLink telemetry log (.tlog): no whole record of the "
                       f"{dialect.DIALECT_NAME} dialect")


def _decode(path: pathlib.Path):
    """read_tlog, with one warning when bytes are left over (a truncated last record, frames the gate refuses)."""
    size = path.stat().st_size
    used = count = 0
    for stamp, msg in read_tlog(path):
        used += tlog._STAMP.size + len(msg.get_msgbuf())
        count += 1
        yield stamp, msg
    if used < size:
        _warn(f"{path}: {size - used} of {size} bytes not decoded (a truncated last record, or frames the "
              f"inbound gate refuses: unknown id, bad checksum); {count} messages decoded")


class SimClock:
    """``--time sim``: a message's own time_usec / time_boot_ms in us, else the last one seen (None before)."""

    def __init__(self):
        self.now = None

    def stamp(self, msg) -> int | None:
        for field, scale in _TIME_FIELDS:
            v = getattr(msg, field, None)
            if v is not None:
                self.now = int(v) * scale
                break
        return self.now


def records(files, wanted=None, time: str = "wall"):
    """(time stamp in us or None, source file name, message) for every selected message, file by file."""
    for path in files:
        clock = SimClock() if time == "sim" else None
        for stamp, msg in _decode(path):
            if clock is not None:
                stamp = clock.stamp(msg)        # every message moves the clock, selected or not
            if wanted is None or msg.get_type() in wanted:
                yield stamp, path.name, msg


# ----------------------------------------------------------------------------- output

class Outputs:
    """Output files written whole: each a temporary file beside it, renamed by :meth:`commit`."""

    def __init__(self):
        self.pending: list = []

    def open(self, path):
        path = pathlib.Path(path)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        except OSError as exc:
            raise LogError(f"--out {path}: cannot write: {exc.strerror or exc}") from None
        os.fchmod(fd, 0o644)
        fh = os.fdopen(fd, "w", newline="")
        self.pending.append((fh, tmp, path))
        return fh

    def commit(self) -> list[pathlib.Path]:
        for fh, tmp, path in self.pending:
            fh.close()
            os.replace(tmp, path)
        done = [path for _, _, path in self.pending]
        self.pending = []
        return done

    def abort(self) -> None:
        for fh, tmp, _ in self.pending:
            fh.close()
            try:
                os.unlink(tmp)
            except OSError:
                pass
        self.pending = []


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


class JsonSink:
    """JSON Lines: one object per message."""

    def __init__(self, out):
        self.out = out

    def add(self, stamp, source, layout, msg) -> None:
        obj = {"mavpackettype": layout.name, "timestamp_us": stamp, "source_file": source}
        obj.update({k: _finite(v) for k, v in layout.record(msg).items()})
        self.out.write(json.dumps(obj, allow_nan=False) + "\n")

    def finish(self) -> None:
        pass


class CsvSink:
    """One CSV per message type; ``open_for(layout)`` gives its stream (the header is written here)."""

    def __init__(self, open_for, layouts=()):
        self.open_for = open_for
        self.writers: dict = {}
        for layout in layouts:             # the types asked for get a file even when the log has none
            self._writer(layout)

    def _writer(self, layout):
        w = self.writers.get(layout.name)
        if w is None:
            w = self.writers[layout.name] = csv.writer(self.open_for(layout), lineterminator="\n")
            w.writerow(["timestamp_us", "source_file", *layout.columns])
        return w

    def add(self, stamp, source, layout, msg) -> None:
        row = ["" if stamp is None else stamp, source]
        row += [repr(v) if isinstance(v, float) else v for v in layout.flat(msg)]
        self._writer(layout).writerow(row)

    def finish(self) -> None:
        pass


def _cell(v) -> str:
    if v is None:
        return "-"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _aligned(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [header, *rows]]


class TableSink:
    """Per file and type: count, first and last stamp, rate; with ``show_rows``, each type's rows after it."""

    def __init__(self, out, show_rows: bool):
        self.out = out
        self.show_rows = show_rows
        self.stats: dict = {}          # (file, type) -> [count, first, last]
        self.rows: dict = {}           # type -> (layout, [row cells])

    def add(self, stamp, source, layout, msg) -> None:
        s = self.stats.setdefault((source, layout.name), [0, None, None])
        s[0] += 1
        if stamp is not None:
            s[1] = stamp if s[1] is None else s[1]
            s[2] = stamp
        if self.show_rows:
            _, rows = self.rows.setdefault(layout.name, (layout, []))
            rows.append([_cell(stamp), source, *(_cell(v) for v in layout.flat(msg))])

    @staticmethod
    def _rate(count, first, last) -> str:
        return f"{(count - 1) / ((last - first) / 1e6):.2f}" if first is not None and last > first else "-"

    def finish(self) -> None:
        header = ["source_file", "type", "count", "first_us", "last_us", "rate_hz"]
        rows = [[src, name, str(c), _cell(f), _cell(la), self._rate(c, f, la)]
                for (src, name), (c, f, la) in sorted(self.stats.items())]
        lines = _aligned(header, rows) if rows else ["no messages"]
        for name, (layout, cells) in sorted(self.rows.items()):
            lines += ["", f"{name} ({len(cells)} rows)"]
            lines += _aligned(["timestamp_us", "source_file", *layout.columns], cells)
        self.out.write("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- the command

def _default_format(out) -> str:
    if out is None:
        return "table" if sys.stdout.isatty() else "json"
    p = pathlib.Path(out)
    return "csv" if p.is_dir() or p.suffix == ".csv" else "table" if p.suffix == ".txt" else "json"


def _check_output(fmt: str, out, wanted) -> bool:
    """True if ``--out`` is a folder (one CSV per type there); bad combinations are a LogError."""
    to_dir = out is not None and pathlib.Path(out).is_dir()
    if to_dir and fmt != "csv":
        raise LogError(f"--out {out}: is a folder; only --format csv writes there (one <TYPE>.csv per type)")
    if fmt == "csv" and not to_dir and (wanted is None or len(wanted) > 1):
        raise LogError("--format csv: one message type per output; pass one type (--types NAME) "
                       "or a folder (--out DIR) for one <TYPE>.csv per type")
    return to_dir


def _sink(fmt: str, args, wanted, to_dir: bool, outputs: Outputs, classes: dict):
    def stream(_layout=None):
        return sys.stdout if args.out is None else outputs.open(args.out)

    if fmt == "json":
        return JsonSink(stream())
    if fmt == "table":
        return TableSink(stream(), show_rows=wanted is not None)
    asked = [Layout(classes[n]) for n in wanted or ()]
    if to_dir:
        return CsvSink(lambda layout: outputs.open(pathlib.Path(args.out) / f"{layout.name}.csv"), asked)
    return CsvSink(stream, asked)        # a single type: one stream


def _emit(sink, rows) -> None:
    layouts: dict = {}
    for stamp, source, msg in rows:
        layout = layouts.get(msg.get_type()) or layouts.setdefault(msg.get_type(), Layout(type(msg)))
        sink.add(stamp, source, layout, msg)
    sink.finish()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", metavar="PATH", help="a .tlog file, or a run folder (every *.tlog in it)")
    p.add_argument("--types", metavar="T,...", help="message names, comma separated, any case (default: all)")
    p.add_argument("--format", choices=FORMATS,
                   help="table (default on a terminal), csv (one type per output) or json (JSON Lines)")
    p.add_argument("--time", choices=("wall", "sim"), default="wall",
                   help="timestamp_us: the record's wall-clock stamp (default) or the message's simulation time")
    p.add_argument("--out", metavar="FILE|DIR", help="write here instead of stdout (csv: a folder for one file per type)")


def _run(args) -> int:
    classes = _classes(dialect.load())
    wanted = parse_types(args.types, classes)
    files = tlog_files(args.path)
    fmt = args.format or _default_format(args.out)
    to_dir = _check_output(fmt, args.out, wanted)
    for f in files:
        if args.out is not None and pathlib.Path(args.out).resolve() == f.resolve():
            raise LogError(f"--out {args.out}: is the log being read")
        _check(f)
    outputs = Outputs()
    try:
        sink = _sink(fmt, args, wanted, to_dir, outputs, classes)
        _emit(sink, records(files, None if wanted is None else set(wanted), args.time))
        written = outputs.commit()
    except BaseException:
        outputs.abort()
        raise
    for path in written:
        print(f"wrote {path}")
    return EXIT_OK


def run(args) -> int:
    try:
        return _run(args)
    except LogError as exc:
        print(f"adrc-sitl log: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


def main(argv=None) -> int:
    """``python -m mavlink_defs.logtool`` = ``adrc-sitl log``."""
    p = argparse.ArgumentParser(prog="adrc-sitl log", description=__doc__.strip().splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
