"""Shared-memory rings of fixed-size binary records: the loop's side of the logger.

Single producer (the loop's thread), single consumer (the writer process of
:mod:`eps_rt.logger`), one file in /dev/shm per ring, mapped by both. A 128-byte header holds
the producer's ``head`` and the consumer's ``tail`` (8-byte counters on separate cache lines),
then ``capacity`` records. A record must be complete before the consumer sees its ``head``,
and read before the producer sees the ``tail`` that frees its slot. x86 (total store order)
keeps both in program order, so plain stores do; on a weakly ordered CPU (ARM, POWER, RISC-V)
the counters go through libatomic's acquire loads and release stores (``ldar``/``stlr`` on
aarch64, about 2 us more per push), see :func:`fenced_default`. When a ring is full the
producer drops the record and counts it; it never waits. Records are packed with
``struct.pack_into`` (about a microsecond) and read back as numpy structured arrays of the same
layout: :data:`CYCLE_FIELDS`, :data:`FRAME_FIELDS`,
:data:`EVENT_FIELDS`, :data:`FLOATS_FIELDS`.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import mmap
import os
import platform
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from eps_rt.errors import LogError

HEADER_BYTES = 128
# u64 slots of the header: the producer's 0-7 (head, stop flag, drops), the consumer's 8-15
_HEAD, _STOP, _DROPS, _TAIL, _WRITTEN, _COMMITTED = 0, 1, 2, 8, 9, 10

CYCLE_FIELDS: tuple[tuple[str, str], ...] = (
    ("log_time_ns", "q"), ("cycle", "q"), ("t", "d"), ("lateness_us", "d"),
    ("compute_us", "d"), ("torque_ref_nm", "d"), ("torque_nm", "d"),
    ("rotor_velocity_radps", "d"), ("torque_age_ticks", "q"), ("velocity_age_ticks", "q"),
    ("reference_age_ticks", "q"), ("input_faults", "i"), ("rx_rejected", "i"),
    ("reference_valid", "B"), ("control_active", "B"), ("state", "B"), ("_pad", "B"),
    ("controller_torque_nm", "d"), ("motor_torque_cmd_nm", "d"), ("faults", "i"),
    ("overruns", "q"), ("log_drops", "q"))
"""``/eps/cycle`` record: (name, struct code); doubles keep the values bit-exact. Ages are
64-bit like the cycle counter: a sample lost for 2**31 cycles (24.9 days at 1 kHz) must not
make ``struct.pack_into`` raise in the loop."""

FRAME_FIELDS: tuple[tuple[str, str], ...] = (
    ("log_time_ns", "q"), ("timestamp", "d"), ("id", "I"), ("flags", "B"), ("dlc", "B"),
    ("length", "B"), ("_pad", "B"), ("data", "64s"))
"""``/can/rx`` and ``/can/tx`` record; ``flags`` bits: :data:`FLAG_TX` ... :data:`FLAG_RTR`."""

EVENT_FIELDS: tuple[tuple[str, str], ...] = (
    ("log_time_ns", "q"), ("t", "d"), ("cycle", "q"), ("kind", "16s"), ("state", "16s"),
    ("detail", "200s"))
"""``/eps/event`` record (texts UTF-8, cut to their field)."""

MAX_FLOATS = 32
FLOATS_FIELDS: tuple[tuple[str, str], ...] = (
    ("log_time_ns", "q"), ("topic", "H"), ("count", "H"), ("_pad", "I"),
    ("values", f"{MAX_FLOATS}d"))
"""Record of an extra topic: up to :data:`MAX_FLOATS` named floats (``/sim/state``)."""

FLAG_TX, FLAG_EXT, FLAG_FD, FLAG_BRS, FLAG_ERR, FLAG_RTR = 1, 2, 4, 8, 16, 32
STATE_NAMES = ("INIT", "ACTIVE", "DEGRADED", "SAFE_STOP", "FAULT")


def _struct(fields: Sequence[tuple[str, str]]) -> struct.Struct:
    return struct.Struct("<" + "".join(code for _, code in fields))


def _dtype(fields: Sequence[tuple[str, str]]) -> np.dtype:
    conv = {"q": "<i8", "d": "<f8", "i": "<i4", "I": "<u4", "B": "u1", "H": "<u2"}
    out = []
    for name, code in fields:
        if code.endswith("s") and name == "data":
            out.append((name, "u1", (int(code[:-1]),)))   # raw bytes: S would strip NULs
        elif code.endswith("s"):
            out.append((name, f"S{code[:-1]}"))
        elif code.endswith("d") and len(code) > 1:
            out.append((name, "<f8", (int(code[:-1]),)))
        else:
            out.append((name, conv[code]))
    return np.dtype(out)


_TSO_MACHINES = frozenset({"x86_64", "amd64", "i386", "i486", "i586", "i686", "x86"})
"""``platform.machine()`` names of CPUs whose stores are seen in program order (x86-TSO)."""

_ACQUIRE, _RELEASE = 2, 3          # __ATOMIC_ACQUIRE, __ATOMIC_RELEASE (GCC's memory orders)


def fenced_default(machine: str | None = None) -> bool:
    """Whether a ring on this CPU needs ordered loads and stores of its counters: True except
    on x86, whose total store order makes the plain stores correct (and cheapest)."""
    return (machine if machine is not None else platform.machine()).lower() not in _TSO_MACHINES


class _Atomics:
    """libatomic's 8-byte ``__atomic_load_8`` / ``__atomic_store_8`` through ctypes: what a
    C ring would write as ``atomic_load_explicit(p, memory_order_acquire)`` and a release
    store. Python has no memory fence of its own; the opaque call also keeps the interpreter's
    copy of the record (``struct.pack_into``) before the store that publishes it."""

    def __init__(self, library: str = "atomic") -> None:
        found = ctypes.util.find_library(library)
        try:
            lib = ctypes.CDLL(found or f"lib{library}.so.1")
            # (getattr: a double-underscore name in a class body would be name-mangled)
            load, store = getattr(lib, "__atomic_load_8"), getattr(lib, "__atomic_store_8")
        except (OSError, AttributeError) as error:
            raise LogError(
                f"the log ring needs lib{library} (ordered loads and stores on this "
                f"{platform.machine() or 'unknown'} CPU): {error}; install it "
                f"(Debian: apt-get install libatomic1) or run with logging off") from None
        load.argtypes, load.restype = [ctypes.c_void_p, ctypes.c_int], ctypes.c_uint64
        store.argtypes, store.restype = [ctypes.c_void_p, ctypes.c_uint64, ctypes.c_int], None
        self.load, self.store = load, store


_atomics: _Atomics | None = None


def _get_atomics() -> _Atomics:
    global _atomics
    if _atomics is None:
        _atomics = _Atomics()
    return _atomics


def _allocate(fd: int, size: int) -> None:
    """Size the file and reserve its blocks (ENOSPC now rather than SIGBUS later)."""
    os.ftruncate(fd, size)
    allocate = getattr(os, "posix_fallocate", None)       # not on macOS
    if allocate is None:
        return
    try:
        allocate(fd, 0, size)
    except OSError as error:
        if error.errno not in (errno.EOPNOTSUPP, errno.EINVAL):   # a file system without it
            raise


class Ring:
    """One single-producer single-consumer ring of fixed-size records in a mmap'd file.

    Parameters
    ----------
    path : str
        File (in /dev/shm) holding the ring.
    fields : sequence of (name, struct code)
        Record layout.
    capacity : int
        Records; created when ``create``.
    create : bool
        Producer side: create and size the file.
    fenced : bool, optional
        Counters through acquire loads and release stores (libatomic); default
        :func:`fenced_default` (off on x86 only). Both sides of one ring must agree on a
        weakly ordered CPU; on x86 either works, which is how the fenced path is tested.

    Raises
    ------
    LogError
        ``fenced`` and libatomic is missing (before the loop starts).
    """

    _base: Any = None
    """ctypes view of the mapping (fenced rings only, until :meth:`close`), released before the
    mapping closes."""

    def __init__(self, path: str, fields: Sequence[tuple[str, str]], capacity: int,
                 create: bool, fenced: bool | None = None) -> None:
        self.path = path
        self.codec = _struct(fields)
        self.dtype = _dtype(fields)
        if self.codec.size != self.dtype.itemsize:
            raise LogError(f"ring layout mismatch: struct {self.codec.size} B, "
                           f"numpy {self.dtype.itemsize} B")
        self.capacity = capacity
        self.fenced = fenced_default() if fenced is None else bool(fenced)
        # libatomic before the file: a missing one leaves no ring file behind in /dev/shm
        atomics = _get_atomics() if self.fenced else None
        size = HEADER_BYTES + capacity * self.codec.size
        flags = os.O_RDWR | (os.O_CREAT | os.O_EXCL if create else 0)
        fd = os.open(path, flags, 0o600)
        try:
            if create:
                # allocated, not only sized: a sparse file on a full tmpfs (/dev/shm) maps,
                # then kills the producer with SIGBUS when a push first touches a page
                # the file system cannot back; allocating fails here, before the loop
                try:
                    _allocate(fd, size)
                except OSError:
                    os.close(fd)
                    fd = -1
                    os.unlink(path)
                    raise
            self.buf = mmap.mmap(fd, size)
        finally:
            if fd >= 0:
                os.close(fd)
        self._index = memoryview(self.buf)[:HEADER_BYTES].cast("Q")
        if atomics is not None:
            self._base = ctypes.c_char.from_buffer(self.buf)
            address = ctypes.addressof(self._base)
            self._load, self._store = atomics.load, atomics.store
            self._base_address = address
            self._head_address = address + 8 * _HEAD
            self._tail_address = address + 8 * _TAIL
            self.push = self._push_fenced            # type: ignore[method-assign]
        self._head = self._index[_HEAD]
        self.drops = 0
        self._pack_into = self.codec.pack_into
        self._size = self.codec.size

    # producer side ----------------------------------------------------------------------
    def push(self, *values: Any) -> bool:
        """Append one record; False (and one more drop) if the ring is full."""
        head = self._head
        if head - self._index[_TAIL] >= self.capacity:
            self.drops += 1
            self._index[_DROPS] = self.drops
            return False
        self._pack_into(self.buf, HEADER_BYTES + (head % self.capacity) * self._size, *values)
        self._head = head + 1
        self._index[_HEAD] = head + 1
        return True

    def _push_fenced(self, *values: Any) -> bool:
        """`push` on a weakly ordered CPU: the tail read before the slot is written (acquire),
        the record written before its head is seen (release)."""
        head = self._head
        if head - self._load(self._tail_address, _ACQUIRE) >= self.capacity:
            self.drops += 1
            self._index[_DROPS] = self.drops     # (read after the stop flag, below)
            return False
        self._pack_into(self.buf, HEADER_BYTES + (head % self.capacity) * self._size, *values)
        self._head = head + 1
        self._store(self._head_address, head + 1, _RELEASE)
        return True

    def request_stop(self) -> None:
        if self._base is not None:  # fenced: the last records and drop count before the flag
            self._store(self._base_address + 8 * _STOP, 1, _RELEASE)
        else:
            self._index[_STOP] = 1

    @property
    def producer_drops(self) -> int:
        """Records the producer dropped (the ring full), as it published them: the consumer's
        view of :attr:`drops`, final once :meth:`stop_requested` is true."""
        return self._index[_DROPS]

    @property
    def written(self) -> int:
        """Records the consumer has taken out (final count after :meth:`close`)."""
        if self._written_final is not None:
            return self._written_final
        return self._index[_WRITTEN]

    _written_final: int | None = None

    @property
    def pushed(self) -> int:
        """Records the producer put in (dropped ones not counted)."""
        return self._head

    @property
    def committed(self) -> int:
        """Records the consumer says are safe in the file (:meth:`set_committed`)."""
        if self._committed_final is not None:
            return self._committed_final
        return self._index[_COMMITTED]

    _committed_final: int | None = None

    # consumer side ----------------------------------------------------------------------
    def stop_requested(self) -> bool:
        if self._base is not None:
            return self._load(self._base_address + 8 * _STOP, _ACQUIRE) != 0
        return self._index[_STOP] != 0

    def pop_all(self) -> np.ndarray:
        """Every record pushed since the last call, oldest first (a copy)."""
        fenced = self._base is not None
        head = self._load(self._head_address, _ACQUIRE) if fenced else self._index[_HEAD]
        tail = self._index[_TAIL]
        n = head - tail
        if n <= 0:
            return np.empty(0, dtype=self.dtype)
        start = tail % self.capacity
        first = min(n, self.capacity - start)
        arr = np.frombuffer(self.buf, dtype=self.dtype, count=self.capacity,
                            offset=HEADER_BYTES)
        out = arr[start:start + first].copy()
        if first < n:
            out = np.concatenate([out, arr[:n - first]])
        del arr                                  # (an export of the mapping: close() needs none)
        if fenced:                               # the copies are made before the slots are freed
            self._store(self._tail_address, head, _RELEASE)
        else:
            self._index[_TAIL] = head
        self._index[_WRITTEN] = self._index[_WRITTEN] + n
        return out

    def set_committed(self, records: int) -> None:
        """Consumer: the first ``records`` records taken out are in the file (their chunk is
        closed); the producer counts the others as lost if the consumer dies."""
        self._index[_COMMITTED] = records

    def close(self) -> None:
        with contextlib.suppress(BufferError, ValueError):
            self._written_final = self._index[_WRITTEN]
            self._committed_final = self._index[_COMMITTED]
            self._index.release()
            # after close the fenced calls would store to an unmapped address (a segfault of
            # the loop's process); the plain paths raise ValueError on the released view
            self._base = None
            self.__dict__.pop("push", None)
            self.buf.close()
