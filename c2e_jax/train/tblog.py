"""TensorBoard scalars of the trainer's metric rows (`TensorBoardLogger`), and a reader.

Each row of `c2e_jax.train.outputs.chunk_rows` (one seed / sweep point / iteration) becomes
one scalar per numeric column (tag = column name: ``reward_per_step``, ``reward.<agent>``,
``critic_loss``, ...), at step = the row's ``episode``, in the TensorBoard *run*
(sub-directory) ``seed_<s>`` (``point_<p>/seed_<s>`` with a sweep, whose values are also
logged as the ``sweep.<field>`` tags), so TensorBoard overlays the seeds. NaN values (the
learner metrics before the first update) are not written.

Writer: tensorboardX's ``SummaryWriter`` when it is installed (``pip install -e
".[tensorboard]"``), otherwise a small built-in writer of the same event-file format
(TFRecord framing with masked CRC32C, `Event` / `Summary` protobufs with ``simple_value``),
so ``log=tensorboard`` needs no extra package. `read_scalars` reads either back.

Wiring into `c2e_jax.train.driver.train` (plus a field ``log: str = "csv"`` in `TrainConfig`,
"csv | tensorboard", checked in `cli.validate`)::

    from c2e_jax.train.tblog import TensorBoardLogger
    tb = (TensorBoardLogger(os.path.join(out, "tensorboard"),         # after `it = int(...)`
                            purge_step=it * cfg.n_envs + 1 if resume else None)
          if writer and cfg.log == "tensorboard" else None)
    if tb: tb.write_rows(new)     # in the chunk loop, next to `outputs.append_csv(...)`
    if tb: tb.close()             # in the `finally:` block, next to `mngr.close()`

``purge_step`` makes TensorBoard drop the events a killed run logged after its last
checkpoint (steps >= purge_step), so a resumed run shows each episode once.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import time

SKIP_COLUMNS = ("seed", "point", "episode")
_counter = [0]


def run_name(row: dict) -> str:
    """TensorBoard run (sub-directory) of a row: seed_<s>, or point_<p>/seed_<s> in sweeps."""
    seed = f"seed_{int(row['seed'])}"
    if any(k.startswith("sweep.") for k in row):
        return f"point_{int(row['point'])}/{seed}"
    return seed


def scalars(row: dict) -> dict[str, float]:
    """The finite numeric columns of a row, as {tag: value}."""
    out = {}
    for k, v in row.items():
        if k in SKIP_COLUMNS or isinstance(v, bool) or not isinstance(v, int | float):
            continue
        if math.isfinite(v):
            out[k] = float(v)
    return out


def _unique_suffix() -> str:
    _counter[0] += 1
    return f".{os.getpid()}.{_counter[0]:06d}"


class TensorBoardLogger:
    """Writes metric rows as TensorBoard scalars under ``logdir`` (see the module doc).

    Args:
      logdir: the root directory (``tensorboard --logdir`` it); created if missing.
      purge_step: when resuming, the first step not yet logged (TensorBoard discards events
        of the earlier session with step >= purge_step).
      backend: "auto" (tensorboardX if importable), "tensorboardX" or "builtin".
    """

    def __init__(self, logdir: str, purge_step: int | None = None, backend: str = "auto"):
        if backend not in ("auto", "tensorboardX", "builtin"):
            raise ValueError(f"backend={backend!r}: accepted: auto, tensorboardX, builtin")
        if backend == "auto":
            try:
                import tensorboardX  # noqa: F401

                backend = "tensorboardX"
            except ImportError:
                backend = "builtin"
        self.logdir, self.purge_step, self.backend = logdir, purge_step, backend
        self._writers: dict[str, object] = {}
        os.makedirs(logdir, exist_ok=True)

    def _writer(self, run: str):
        w = self._writers.get(run)
        if w is None:
            path = os.path.join(self.logdir, run)
            if self.backend == "tensorboardX":
                from tensorboardX import SummaryWriter

                w = SummaryWriter(path, purge_step=self.purge_step,
                                  filename_suffix=_unique_suffix())
            else:
                w = EventFileWriter(path, purge_step=self.purge_step)
            self._writers[run] = w
        return w

    def write_rows(self, rows: list[dict]) -> None:
        """One scalar per finite numeric column of every row, step = row["episode"]."""
        for row in rows:
            w = self._writer(run_name(row))
            step = int(row["episode"])
            for tag, v in scalars(row).items():
                w.add_scalar(tag, v, step)
        self.flush()

    def flush(self) -> None:
        for w in self._writers.values():
            w.flush()

    def close(self) -> None:
        for w in self._writers.values():
            w.close()
        self._writers.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------- built-in event writer
def _crc32c_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli) of `data`."""
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked_crc(data: bytes) -> int:
    """TFRecord's masked CRC32C."""
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _len_field(field: int, payload: bytes) -> bytes:
    return _varint(field << 3 | 2) + _varint(len(payload)) + payload


def encode_event(wall_time: float, step: int, *, file_version: str | None = None,
                 scalar: tuple[str, float] | None = None, session_start: bool = False) -> bytes:
    """A serialized tensorflow `Event` (wall_time=1, step=2, file_version=3, summary=5,
    session_log=7; Summary.Value: tag=1, simple_value=2; SessionLog.status=1, START=1)."""
    msg = b"\x09" + struct.pack("<d", wall_time) + b"\x10" + _varint(step)
    if file_version is not None:
        msg += _len_field(3, file_version.encode())
    if scalar is not None:
        tag, v = scalar
        value = _len_field(1, tag.encode()) + b"\x15" + struct.pack("<f", v)
        msg += _len_field(5, _len_field(1, value))
    if session_start:
        msg += _len_field(7, b"\x08\x01")  # SessionLog.status = START
    return msg


def frame(record: bytes) -> bytes:
    """One TFRecord: length, masked CRC of the length, data, masked CRC of the data."""
    n = struct.pack("<Q", len(record))
    return n + struct.pack("<I", masked_crc(n)) + record + struct.pack("<I", masked_crc(record))


class EventFileWriter:
    """Minimal event-file writer with tensorboardX's ``add_scalar / flush / close``."""

    def __init__(self, logdir: str, purge_step: int | None = None):
        os.makedirs(logdir, exist_ok=True)
        name = (f"events.out.tfevents.{int(time.time()):010d}.{socket.gethostname()}"
                f"{_unique_suffix()}")
        self.path = os.path.join(logdir, name)
        self._f = open(self.path, "wb")
        self._f.write(frame(encode_event(time.time(), 0, file_version="brain.Event:2")))
        if purge_step is not None:
            self._f.write(frame(encode_event(time.time(), int(purge_step),
                                             session_start=True)))

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self._f.write(frame(encode_event(time.time(), int(step),
                                         scalar=(tag, float(value)))))

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


# --------------------------------------------------------------------------- reader
def read_records(path: str) -> list[bytes]:
    """The records of a TFRecord file (ValueError on a bad CRC or a truncated record)."""
    out = []
    with open(path, "rb") as f:
        data = f.read()
    i = 0
    while i < len(data):
        if i + 12 > len(data):
            raise ValueError(f"{path}: truncated record header at byte {i}")
        n_bytes = data[i:i + 8]
        (n,) = struct.unpack("<Q", n_bytes)
        if struct.unpack("<I", data[i + 8:i + 12])[0] != masked_crc(n_bytes):
            raise ValueError(f"{path}: bad length CRC at byte {i}")
        rec = data[i + 12:i + 12 + n]
        if len(rec) != n or i + 16 + n > len(data):
            raise ValueError(f"{path}: truncated record at byte {i}")
        if struct.unpack("<I", data[i + 12 + n:i + 16 + n])[0] != masked_crc(rec):
            raise ValueError(f"{path}: bad data CRC at byte {i}")
        out.append(rec)
        i += 16 + n
    return out


def _fields(buf: bytes):
    """(field number, wire type, value) of a protobuf message (varint, 64-bit, bytes, 32-bit)."""
    i = 0
    while i < len(buf):
        key, i = _read_varint(buf, i)
        field, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _read_varint(buf, i)
        elif wt == 1:
            v, i = buf[i:i + 8], i + 8
        elif wt == 2:
            n, i = _read_varint(buf, i)
            v, i = buf[i:i + n], i + n
        elif wt == 5:
            v, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wt}")
        yield field, wt, v


def _read_varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = n = 0
    while True:
        b = buf[i]
        i += 1
        n |= (b & 0x7F) << shift
        if not b & 0x80:
            return n, i
        shift += 7


def decode_event(rec: bytes) -> dict:
    """{step, wall_time, scalars: [(tag, value)], session_start: bool} of an Event."""
    ev = {"step": 0, "wall_time": 0.0, "scalars": [], "session_start": False}
    for field, _wt, v in _fields(rec):
        if field == 1:
            ev["wall_time"] = struct.unpack("<d", v)[0]
        elif field == 2:
            ev["step"] = v
        elif field == 5:
            for f2, _w2, val in _fields(v):
                if f2 != 1:
                    continue
                tag, sv = None, None
                for f3, _w3, x in _fields(val):
                    if f3 == 1:
                        tag = x.decode()
                    elif f3 == 2:
                        sv = struct.unpack("<f", x)[0]
                if tag is not None and sv is not None:
                    ev["scalars"].append((tag, sv))
        elif field == 7:
            ev["session_start"] = any(f == 1 and x == 1 for f, _w, x in _fields(v))
    return ev


def read_scalars(logdir: str) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """{run: {tag: [(step, value), ...]}} of every event file under `logdir`, files in name
    order, with TensorBoard's purge rule (a session START at step s drops that run's earlier
    events with step >= s)."""
    out: dict[str, dict[str, list]] = {}
    for root, _dirs, files in os.walk(logdir):
        evs = sorted(f for f in files if ".tfevents." in f)
        if not evs:
            continue
        run = os.path.relpath(root, logdir).replace(os.sep, "/")
        tags = out.setdefault(run, {})
        for name in evs:
            for rec in read_records(os.path.join(root, name)):
                ev = decode_event(rec)
                if ev["session_start"]:
                    for t in tags:
                        tags[t] = [(s, v) for s, v in tags[t] if s < ev["step"]]
                for tag, v in ev["scalars"]:
                    tags.setdefault(tag, []).append((ev["step"], v))
    return out
