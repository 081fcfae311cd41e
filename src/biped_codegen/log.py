"""The plant's log: one row per control instant, saved as ``log.npz`` and ``log.csv``."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from biped_codegen.outputs import write_atomic

#: Logged arrays and the width of one row of each (0: a scalar per row).
COLUMNS: dict[str, int] = {
    "t": 0,  # s
    "phase": 0,  # 0 SSP, 1 DSP
    "steps": 0,  # touchdowns so far
    "theta": 5,  # rad, current labels
    "dtheta": 5,  # rad/s
    "u": 5,  # actuator torques applied at the end of the interval, N m
    "base_x": 0,  # world x of the base foot, m
    "rear_x": 0,  # world x of the rear foot in DSP (NaN in SSP), m
    "com": 2,  # world CoM position, m
    "dcom": 2,  # CoM velocity, m/s
    "hip": 2,  # world hip position, m
    "swing_tip": 2,  # world swing-tip position, m
    "reaction": 4,  # ground force on base foot (Fx, Fy) and rear foot (Fx, Fy; 0 in SSP), N
    "disturbance": 5,  # true total disturbance, generalized force on theta, N m
    "cop": 0,  # centre of pressure of the base foot relative to its ankle, m
}


class Log:
    """Rows appended by the plant; :meth:`arrays` gives one numpy array per column."""

    def __init__(self) -> None:
        self._rows: dict[str, list] = {k: [] for k in COLUMNS}
        self.events: list[dict] = []
        self.extra: dict[str, np.ndarray] = {}  # per-row arrays added by others (e.g. estimate)

    def set_extra(self, name: str, values: np.ndarray) -> None:
        """Attach a per-row array (one row per log row), saved and loaded with the log."""
        values = np.asarray(values, dtype=float)
        if name in COLUMNS or name == "events":
            raise ValueError(f"log column {name!r} exists already")
        if values.shape[0] != len(self):
            raise ValueError(f"{name}: {values.shape[0]} rows, the log has {len(self)}")
        self.extra[name] = values

    def append(self, **row) -> None:
        missing = set(COLUMNS) - set(row)
        if missing:
            raise KeyError(f"log row lacks {sorted(missing)}")
        for k in COLUMNS:
            self._rows[k].append(row[k])

    def event(self, t: float, kind: str, **detail) -> None:
        """Record an event (touchdown, lift-off, fall, push, fault, ...)."""
        if "t" in detail or "kind" in detail:
            raise ValueError("event details must not be named 't' or 'kind'")
        self.events.append({"t": float(t), "kind": kind, **detail})

    def last(self, name: str):
        """The most recent row of one column."""
        return self._rows[name][-1]

    def __len__(self) -> int:
        return len(self._rows["t"])

    def arrays(self) -> dict[str, np.ndarray]:
        """Column name -> array of shape (rows,) or (rows, width)."""
        out = {}
        for k, width in COLUMNS.items():
            dtype = int if k in ("phase", "steps") else float
            a = np.asarray(self._rows[k], dtype=dtype)
            if width and a.size == 0:
                a = a.reshape(0, width)
            out[k] = a
        out.update(self.extra)
        return out

    def save(self, folder: str | Path) -> None:
        """Write ``log.npz`` (arrays and events) and ``log.csv`` (header, one row a line)."""
        folder = Path(folder)
        arrays = self.arrays()
        buf = io.BytesIO()
        np.savez(buf, **arrays, events=np.array(json.dumps(self.events)))
        write_atomic(folder / "log.npz", buf.getvalue())
        widths = {**COLUMNS, **{k: (v.shape[1] if v.ndim > 1 else 0)
                                for k, v in self.extra.items()}}
        header = []
        for k, width in widths.items():
            header += [k] if width == 0 else [f"{k}_{i + 1}" for i in range(width)]
        text = io.StringIO()
        w = csv.writer(text)
        w.writerow(header)
        for r in range(len(self)):
            row = []
            for k, width in widths.items():
                v = arrays[k][r]
                row += [repr(v.item())] if width == 0 else [repr(float(x)) for x in v]
            w.writerow(row)
        write_atomic(folder / "log.csv", text.getvalue().encode())

    @classmethod
    def load(cls, folder: str | Path) -> Log:
        """Read a log written by :meth:`save`."""
        path = Path(folder) / "log.npz"
        with np.load(path) as data:
            log = cls()
            for k in COLUMNS:
                if k not in data:
                    raise ValueError(f"{path}: array {k!r} missing")
                log._rows[k] = list(data[k])
            log.events = json.loads(str(data["events"]))
            for k in data.files:
                if k not in COLUMNS and k != "events":
                    log.extra[k] = data[k]
        return log
