"""The firmware app's C core (``firmware/mbrl_app/src/mbrl_core.c``) built for the host, via ctypes.

The simulated Crazyflie (:class:`sim.udp_firmware.Firmware`) hands every app-channel payload to
this library and asks it which PWMs to apply, so the hardware tests exercise the packet decoder,
STOP latch, watchdog and sequence echo that fly on the robot, not a model of them.

:func:`load` builds ``mbrl_core.c`` with the host's ``cc``/``gcc`` into
``build/host_core/libmbrl_core-<hash>.so`` on first use (``<hash>``: of the sources and flags, so
an edited source gets a new library), under an ``flock`` so concurrent test processes build it
once, written to a temporary name and renamed into place. ``MBRL_CORE_LIB=/path/lib.so`` loads
that library instead (the tests use it to fly a deliberately broken core). Where no C compiler
exists, :func:`load` raises :class:`CoreUnavailable` with the reason; the caller decides whether
a pure-Python stand-in is acceptable (see :class:`sim.udp_firmware.Firmware`).
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC_DIR = os.path.join(ROOT, "firmware", "mbrl_app", "src")
SOURCES = ("mbrl_core.c", "mbrl_core.h", "mbrl_packet.h")
BUILD_DIR = os.path.join(ROOT, "build", "host_core")
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC")
ENV_LIB = "MBRL_CORE_LIB"


class CoreUnavailable(RuntimeError):
    """The C core could not be built or loaded; the message says why."""


class CoreState(ctypes.Structure):
    """``mbrl_core_t`` of ``mbrl_core.h`` (same field order and types; the C ABI pads it)."""

    _fields_ = [
        ("pwm", ctypes.c_uint16 * 4),
        ("seq", ctypes.c_uint16),
        ("last_ms", ctypes.c_uint32),
        ("have_cmd", ctypes.c_uint8),
        ("latched", ctypes.c_uint8),
        ("wd_ms", ctypes.c_uint16),
        ("n_rejected", ctypes.c_uint32),
    ]


def compiler() -> str | None:
    """The host C compiler (``$CC``, ``cc`` or ``gcc``), or None."""
    for name in (os.environ.get("CC", ""), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def build(src_dir: str = SRC_DIR, out_dir: str = BUILD_DIR) -> str:
    """Builds (once per source hash) and returns the path of the shared library.

    Raises:
      CoreUnavailable: no C compiler, or the compiler failed (its stderr in the message).
    """
    cc = compiler()
    if cc is None:
        raise CoreUnavailable("no C compiler (cc/gcc) on PATH to build firmware/mbrl_app")
    h = hashlib.sha256(" ".join(CFLAGS).encode())
    for name in SOURCES:
        with open(os.path.join(src_dir, name), "rb") as f:
            h.update(f.read())
    os.makedirs(out_dir, exist_ok=True)
    lib = os.path.join(out_dir, f"libmbrl_core-{h.hexdigest()[:16]}.so")
    if os.path.exists(lib):
        return lib
    with open(os.path.join(out_dir, ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building the same library
        if os.path.exists(lib):
            return lib
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
        os.close(fd)
        cmd = [cc, *CFLAGS, "-I" + src_dir, os.path.join(src_dir, "mbrl_core.c"), "-o", tmp]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            os.unlink(tmp)
            raise CoreUnavailable(f"{' '.join(cmd)} failed:\n{r.stderr.strip()}")
        os.replace(tmp, lib)
    return lib


def load(path: str | None = None) -> tuple[ctypes.CDLL, str]:
    """The loaded library with typed functions, and its path (``path``, ``$MBRL_CORE_LIB`` or
    a fresh :func:`build`)."""
    path = path or os.environ.get(ENV_LIB) or build()
    try:
        lib = ctypes.CDLL(path)
    except OSError as e:
        raise CoreUnavailable(f"cannot load {path}: {e}") from e
    p = ctypes.POINTER(CoreState)
    lib.mbrl_core_init.argtypes = [p, ctypes.c_uint16]
    lib.mbrl_core_init.restype = None
    lib.mbrl_core_on_packet.argtypes = [p, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint32]
    lib.mbrl_core_on_packet.restype = ctypes.c_int
    lib.mbrl_core_output.argtypes = [p, ctypes.c_uint32, ctypes.POINTER(ctypes.c_uint16)]
    lib.mbrl_core_output.restype = None
    return lib, path


def tick_ms(t: float) -> int:
    """A monotonic time in seconds as the firmware's 32-bit millisecond tick (it wraps)."""
    return int(t * 1000.0) & 0xFFFFFFFF


class HostCore:
    """One ``mbrl_core_t`` driven through the C functions (times in monotonic seconds)."""

    kind = "c"

    def __init__(self, wd_ms: int, path: str | None = None):
        self.lib, self.path = load(path)
        self.state = CoreState()
        self._out = (ctypes.c_uint16 * 4)()
        self.init(wd_ms)

    def init(self, wd_ms: int) -> None:
        """``mbrl_core_init``: no command, not latched, watchdog ``wd_ms``."""
        self.lib.mbrl_core_init(ctypes.byref(self.state), wd_ms)

    def on_packet(self, data: bytes, now: float) -> int:
        """``mbrl_core_on_packet``: 0 accepted, -1 rejected."""
        return self.lib.mbrl_core_on_packet(
            ctypes.byref(self.state), bytes(data), len(data), tick_ms(now)
        )

    def output(self, now: float) -> tuple[int, int, int, int]:
        """``mbrl_core_output``: the PWMs the app outputs at ``now``."""
        self.lib.mbrl_core_output(ctypes.byref(self.state), tick_ms(now), self._out)
        return tuple(self._out)

    @property
    def seq(self) -> int:
        return self.state.seq

    @property
    def last_pwm(self) -> tuple[int, int, int, int]:
        return tuple(self.state.pwm)

    @property
    def last_ms(self) -> int:
        return self.state.last_ms

    @property
    def latched(self) -> bool:
        return bool(self.state.latched)

    @property
    def have_cmd(self) -> bool:
        return bool(self.state.have_cmd)

    @property
    def wd_ms(self) -> int:
        return self.state.wd_ms

    @wd_ms.setter
    def wd_ms(self, v: int) -> None:
        self.state.wd_ms = v

    @property
    def n_rejected(self) -> int:
        return self.state.n_rejected
