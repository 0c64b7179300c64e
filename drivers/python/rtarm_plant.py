#!/usr/bin/env python3
"""rtarm_plant.py: the simulated 3-joint arm of rtarm as a Python plant driver.

A drop-in for ``rtarm-plant-sim``: the same config file, the same messages, the
same lockstep, the same watchdog and the same exit codes::

    python3 drivers/python/rtarm_plant.py --config "$RTARM_PLANT_CONFIG"

It is the example a driver author starts from (docs/protocol.md is the
contract; ``protocol/src`` is its source of truth):

* the messages are ``ctypes.Structure`` s with the layout of
  ``protocol/src/messages.rs`` and the iceoryx2 type names of its
  ``#[type_name]`` attributes (checked at import);
* the services are opened with the settings of ``protocol/src/names.rs``
  (iceoryx2 refuses a mismatch) in the iceoryx2 domain of ``[ipc]``, built
  like ``ipc/src/ports.rs`` ``open_node`` builds it;
* the dynamics are Eq. (68) ported from the Rust plant (``model/src/dynamics.rs``,
  ``model/src/kinematics.rs``, ``plant-sim/src/lib.rs``) operation by operation,
  in nalgebra's order of summation, so the trajectory equals the Rust
  plant's bit for bit on the same machine (same libm);
* the lockstep server and the watchdog follow ``plant-sim/src/server.rs``.

``--misbehave KIND`` breaks one rule on purpose (a test aid for the
conformance suite, see README.md).

Exit status: 0 stopped normally (run.ticks reached, controller shutdown,
signal); 1 bad config or setup failure (iceoryx2, no controller); 2 the run
ended in a fault (controller lost at start, integration fault).

Only the standard library is needed to import this module (layout checks,
config parsing, dynamics); iceoryx2 is imported when the server starts.
"""

import argparse
import ctypes
import math
import os
import re
import signal
import sys
import time

try:
    import tomllib
except ImportError:  # Python < 3.11 (requirements.txt installs tomli there)
    import tomli as tomllib

# --------------------------------------------------------------------------
# The wire contract (protocol/src). Defined once here; the Rust system test
# tests/tests/python_peer.rs checks every number below against rtarm_protocol.
# --------------------------------------------------------------------------

#: Version of the wire contract (protocol/src/lib.rs).
PROTOCOL_VERSION = 3

N_JOINTS = 3
N_TASK = 2

# JointState.status bits (protocol state_status).
SAFE_TORQUE = 1 << 0
COMM_LOST = 1 << 1
PLANT_FAULT = 1 << 2
SHUTDOWN = 1 << 3

# TorqueCommand.mode values (protocol command_mode).
MODE_CONTROL = 1
MODE_SAFE = 2
MODE_RESET = 3

# TorqueCommand.flags bits (protocol command_flags).
FLAG_SHUTDOWN = 1 << 0
# With FLAG_SHUTDOWN: the controller's run ended in a fault, a hold or a guard trip.
FLAG_FAULT = 1 << 1

#: Largest torque magnitude a command may carry, N m (plant-sim server.rs).
MAX_COMMAND_TORQUE_NM = 1e4

#: Settings of the state and command services (protocol names.rs lockstep_service).
LOCKSTEP_SERVICE = {
    "subscriber_max_buffer_size": 8,
    "history_size": 1,
    "safe_overflow": True,
    "max_publishers": 1,
    "max_subscribers": 4,
    "max_nodes": 8,
    "subscriber_max_borrowed_samples": 2,
}

#: Settings of the two event services (protocol names.rs event_service).
EVENT_SERVICE = {"max_notifiers": 2, "max_listeners": 4, "max_nodes": 8}


class Header(ctypes.Structure):
    """Common first field of every message (24 bytes)."""

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("instance_id", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name():
        """iceoryx2 type name, as the Rust #[type_name] attribute."""
        return "rtarm::Header"


class JointState(ctypes.Structure):
    """Plant -> controller, once per period (120 bytes)."""

    _fields_ = [
        ("header", Header),
        ("t_s", ctypes.c_double),
        ("status", ctypes.c_uint32),
        ("session", ctypes.c_uint32),
        ("theta", ctypes.c_double * N_JOINTS),
        ("theta_dot", ctypes.c_double * N_JOINTS),
        ("x", ctypes.c_double * N_TASK),
        ("x_dot", ctypes.c_double * N_TASK),
    ]

    @staticmethod
    def type_name():
        """iceoryx2 type name, as the Rust #[type_name] attribute."""
        return "rtarm::JointState"


class TorqueCommand(ctypes.Structure):
    """Controller -> plant, one per state (64 bytes)."""

    _fields_ = [
        ("header", Header),
        ("state_seq", ctypes.c_uint64),
        ("mode", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("tau", ctypes.c_double * N_JOINTS),
    ]

    @staticmethod
    def type_name():
        """iceoryx2 type name, as the Rust #[type_name] attribute."""
        return "rtarm::TorqueCommand"


#: (size, alignment, {field: offset}) of docs/protocol.md.
_EXPECTED_LAYOUT = {
    Header: (24, 8, {"protocol_version": 0, "instance_id": 4, "seq": 8, "stamp_ns": 16}),
    JointState: (120, 8, {"header": 0, "t_s": 24, "status": 32, "session": 36,
                          "theta": 40, "theta_dot": 64, "x": 88, "x_dot": 104}),
    TorqueCommand: (64, 8, {"header": 0, "state_seq": 24, "mode": 32, "flags": 36, "tau": 40}),
}


def layout():
    """Sizes, alignments, offsets and type names of the messages, plus the
    protocol version and the service settings (read by the Rust test)."""
    out = {"PROTOCOL_VERSION": PROTOCOL_VERSION, "lockstep_service": LOCKSTEP_SERVICE,
           "event_service": EVENT_SERVICE, "messages": {}}
    for cls in _EXPECTED_LAYOUT:
        out["messages"][cls.__name__] = {
            "type_name": cls.type_name(),
            "size": ctypes.sizeof(cls),
            "align": ctypes.alignment(cls),
            "offsets": {name: getattr(cls, name).offset for name, _ in cls._fields_},
        }
    return out


def _check_layout():
    for cls, (size, align, offsets) in _EXPECTED_LAYOUT.items():
        got = (ctypes.sizeof(cls), ctypes.alignment(cls),
               {name: getattr(cls, name).offset for name, _ in cls._fields_})
        if got != (size, align, offsets):
            raise ImportError(f"rtarm_plant: {cls.__name__} has layout {got}, the contract says "
                              f"{(size, align, offsets)}")


_check_layout()


def instance_id(prefix):
    """32-bit FNV-1a of the instance prefix: Header.instance_id."""
    h = 0x811C9DC5
    for b in prefix.encode():
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return h


# --------------------------------------------------------------------------
# Config: the rtarm-plant-sim TOML format (plant-sim/src/config.rs,
# ipc/src/config.rs, ipc/src/rt.rs, model/src/*.rs). Unknown keys are refused;
# bounds are named in the error, as the Rust side names them.
# --------------------------------------------------------------------------


class ConfigError(Exception):
    """A config file that cannot be used (exit status 1)."""


def _fmt(v):
    """A number as Rust's Display prints it (no exponent, no trailing .0)."""
    if isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e16:
        return str(int(v))
    if isinstance(v, float) and v != v:
        return "NaN"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return str(v)


def _q(text):
    """A string quoted as Rust's Debug quotes it."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


class _Table:
    """One TOML table: typed reads by key, unknown keys refused at `done()`."""

    def __init__(self, data, path):
        if not isinstance(data, dict):
            raise ConfigError(f"invalid type: `{path}` must be a table")
        self.data, self.path, self.seen = data, path, set()

    def _key(self, k):
        return f"{self.path}.{k}" if self.path else k

    def get(self, k, kind, default=None, required=False):
        self.seen.add(k)
        if k not in self.data:
            if required:
                raise ConfigError(f"missing field `{self._key(k)}`")
            return default
        return kind(self.data[k], self._key(k))

    def table(self, k, required=False):
        self.seen.add(k)
        if k not in self.data:
            if required:
                raise ConfigError(f"missing field `{self._key(k)}`")
            return _Table({}, self._key(k))
        return _Table(self.data[k], self._key(k))

    def done(self, allowed):
        extra = [k for k in self.data if k not in self.seen]
        if extra:
            expected = ", ".join(f"`{a}`" for a in allowed)
            raise ConfigError(f"unknown field `{self._key(extra[0])}`, expected one of {expected}")


def _float(v, key):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"invalid type for `{key}`: expected a number, found {v!r}")
    return float(v)


def _uint(bits):
    def read(v, key):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < (1 << bits):
            raise ConfigError(f"invalid value for `{key}`: expected an unsigned {bits}-bit integer, found {v!r}")
        return v
    return read


def _bool(v, key):
    if not isinstance(v, bool):
        raise ConfigError(f"invalid type for `{key}`: expected a boolean, found {v!r}")
    return v


def _str(v, key):
    if not isinstance(v, str):
        raise ConfigError(f"invalid type for `{key}`: expected a string, found {v!r}")
    return v


def _enum(*variants):
    def read(v, key):
        if v not in variants:
            expected = ", ".join(f"`{x}`" for x in variants)
            raise ConfigError(f"unknown variant `{v}` for `{key}`, expected one of {expected}")
        return v
    return read


def _array3(v, key):
    """Exactly three numbers (rtarm_model::exact::array: never truncated or padded)."""
    if not isinstance(v, list) or len(v) != N_JOINTS:
        raise ConfigError(f"invalid length for `{key}`: expected an array of exactly {N_JOINTS} numbers, found {v!r}")
    return [_float(x, f"{key}[{i}]") for i, x in enumerate(v)]


class _OutOfRange(ConfigError):
    def __init__(self, field, value, bound):
        super().__init__(f"{field} = {_fmt(value)} is out of range: {bound}")


def _finite(v):
    return isinstance(v, float) and math.isfinite(v)


_INSTANCE_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_PREFIX_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def parse_config(text, origin):
    """Parses and validates an rtarm-plant-sim config; returns a plain dict of
    settings. Raises ConfigError naming the field, the value and the bound."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"plant config {origin} is malformed: {e}") from None
    try:
        return _parse(raw, origin)
    except _OutOfRange as e:
        raise ConfigError(f"plant config {origin}: {e}") from None
    except ConfigError as e:
        raise ConfigError(f"plant config {origin} is malformed: {e}") from None


def _parse(raw, origin):
    top = _Table(raw, "")
    c = {"rate_hz": top.get("rate-hz", _float, required=True)}

    ipc = top.table("ipc")
    c["instance"] = ipc.get("instance", _str, "rtarm")
    c["iceoryx2_root"] = ipc.get("iceoryx2-root", _str)
    c["iceoryx2_prefix"] = ipc.get("iceoryx2-prefix", _str)
    c["iceoryx2_config"] = ipc.get("iceoryx2-config", _str)
    ipc.done(["instance", "iceoryx2-root", "iceoryx2-prefix", "iceoryx2-config"])

    tm = top.table("timing", required=True)
    c["pacing"] = tm.get("pacing", _enum("timer", "plant", "fast"), required=True)
    c["wake"] = tm.get("wake", _enum("spin", "event", "sleep-then-spin"), required=True)
    c["spin_margin_us"] = tm.get("spin-margin-us", _uint(64), 100)
    c["peer_timeout_ms"] = tm.get("peer-timeout-ms", _uint(64), 1000)
    c["startup_timeout_ms"] = tm.get("startup-timeout-ms", _uint(64), 10_000)
    c["overrun"] = tm.get("overrun", _enum("catch-up", "skip"), "catch-up")
    tm.done(["pacing", "wake", "spin-margin-us", "peer-timeout-ms", "startup-timeout-ms", "overrun"])

    run = top.table("run")
    c["ticks"] = run.get("ticks", _uint(64))
    run.done(["ticks"])

    rt = top.table("realtime")
    c["rt_policy"] = rt.get("policy", _enum("fifo", "other"), "other")
    c["rt_priority"] = rt.get("priority", _uint(32), 80)
    c["rt_lock_memory"] = rt.get("lock-memory", _bool, False)
    c["rt_cpu"] = rt.get("cpu", _uint(32))
    c["rt_prefault_stack_kib"] = rt.get("prefault-stack-kib", _uint(32), 0)
    rt.done(["policy", "priority", "lock-memory", "cpu", "prefault-stack-kib"])

    wd = top.table("watchdog")
    c["deadline_ms"] = wd.get("deadline-ms", _float, 20.0)
    c["latch_after_misses"] = wd.get("latch-after-misses", _uint(32), 20)
    c["safe_torque"] = wd.get("safe-torque", _enum("zero", "braking"), "braking")
    c["braking_kd_nms"] = wd.get("braking-kd-nms", _array3, [5.0, 5.0, 5.0])
    wd.done(["deadline-ms", "latch-after-misses", "safe-torque", "braking-kd-nms"])

    ini = top.table("initial", required=True)
    c["theta0"] = ini.get("theta-rad", _array3, required=True)
    c["theta_dot0"] = ini.get("theta-dot-rad-s", _array3, [0.0, 0.0, 0.0])
    ini.done(["theta-rad", "theta-dot-rad-s"])

    pl = top.table("plant", required=True)
    geo = pl.table("geometry", required=True)
    c["link_lengths_m"] = geo.get("link-lengths-m", _array3, required=True)
    geo.done(["link-lengths-m"])
    links_t = pl.table("links", required=True)
    links_raw = links_t.get("links", lambda v, k: v, required=True)
    links_t.done(["links"])
    if not isinstance(links_raw, list) or len(links_raw) != N_JOINTS:
        raise ConfigError(f"invalid length for `plant.links.links`: expected exactly {N_JOINTS} links")
    links = []
    for i, lr in enumerate(links_raw):
        lt = _Table(lr, f"plant.links.links[{i}]")
        links.append({k: lt.get(k, _float, required=True)
                      for k in ("mass-kg", "com-m", "inertia-com-kgm2", "friction-nms")})
        lt.done(["mass-kg", "com-m", "inertia-com-kgm2", "friction-nms"])
    c["links"] = links
    integ = pl.table("integrator", required=True)
    c["substeps"] = integ.get("substeps", _uint(32), required=True)
    integ.done(["substeps"])
    pl.done(["geometry", "links", "integrator"])

    top.done(["rate-hz", "ipc", "timing", "run", "realtime", "watchdog", "initial", "plant"])
    _validate(c)
    return c


def _validate(c):
    """The bounds of the Rust validation, in its order (config.rs `parse`)."""
    if not (_finite(c["rate_hz"]) and 10.0 <= c["rate_hz"] <= 100_000.0):
        raise _OutOfRange("rate-hz", c["rate_hz"], "must lie in [10, 100000] Hz")
    for i, l in enumerate(c["link_lengths_m"]):
        if not (_finite(l) and 1e-3 < l < 100.0):
            raise _OutOfRange(f"plant.geometry.link-lengths-m[{i}]", l, "must lie in (0.001, 100) m")
    for i, lk in enumerate(c["links"]):
        f = f"plant.links.links[{i}]."
        m, com, inertia, fr = lk["mass-kg"], lk["com-m"], lk["inertia-com-kgm2"], lk["friction-nms"]
        if not (_finite(m) and 0.0 < m < 1e4):
            raise _OutOfRange(f + "mass-kg", m, "must lie in (0, 1e4) kg")
        if not (_finite(com) and abs(com) < 100.0):
            raise _OutOfRange(f + "com-m", com, "|com| must be below 100 m")
        if not (_finite(inertia) and 0.0 <= inertia < 1e4):
            raise _OutOfRange(f + "inertia-com-kgm2", inertia, "must lie in [0, 1e4) kg m^2")
        if not (_finite(fr) and 0.0 <= fr < 1e4):
            raise _OutOfRange(f + "friction-nms", fr, "must lie in [0, 1e4) N m s")
    if not 1 <= c["substeps"] <= 10_000:
        raise _OutOfRange("plant.integrator.substeps", c["substeps"], "must lie in [1, 10000]")
    for i in range(N_JOINTS):
        th, td = c["theta0"][i], c["theta_dot0"][i]
        if not (_finite(th) and abs(th) <= 100.0):
            raise _OutOfRange(f"initial.theta-rad[{i}]", th, "|theta| must be <= 100 rad")
        if not (_finite(td) and abs(td) <= 100.0):
            raise _OutOfRange(f"initial.theta-dot-rad-s[{i}]", td, "|theta_dot| must be <= 100 rad/s")
    d = c["deadline_ms"]
    if not (_finite(d) and 0.0 < d <= 60_000.0):
        raise _OutOfRange("watchdog.deadline-ms", d, "must lie in (0, 60000] ms")
    min_ms = 2.0 * 1e3 / c["rate_hz"]
    if not d >= min_ms:
        raise _OutOfRange("watchdog.deadline-ms", d,
                          f"must be at least 2 periods ({_fmt(min_ms)} ms at rate-hz = {_fmt(c['rate_hz'])}); "
                          "a shorter deadline applies the safe torque to nearly every command")
    if not 1 <= c["latch_after_misses"] <= 1_000_000:
        raise _OutOfRange("watchdog.latch-after-misses", c["latch_after_misses"], "must lie in [1, 1000000]")
    for i, kd in enumerate(c["braking_kd_nms"]):
        if not (_finite(kd) and 0.0 <= kd <= 1e4):
            raise _OutOfRange(f"watchdog.braking-kd-nms[{i}]", kd, "must lie in [0, 1e4] N m s/rad")
    if not _INSTANCE_RE.match(c["instance"]):
        raise ConfigError(f"ipc.instance: instance prefix {_q(c['instance'])} is invalid: it must be 1-64 "
                          "characters of [A-Za-z0-9_-]")
    root = c["iceoryx2_root"]
    if root is not None and (not root.startswith("/") or len(root.encode()) > 200):
        raise ConfigError(f"ipc.iceoryx2-root = {_q(root)} is invalid: it must be an absolute path of at most 200 bytes")
    prefix = c["iceoryx2_prefix"]
    if prefix is not None and not _PREFIX_RE.match(prefix):
        raise ConfigError(f"ipc.iceoryx2-prefix = {_q(prefix)} is invalid: it must be 1-32 characters of [A-Za-z0-9_-]")
    ice = c["iceoryx2_config"]
    if ice is not None:
        bad = f"ipc.iceoryx2-config = {_q(ice)} is invalid: "
        if not ice.startswith("/"):
            raise ConfigError(bad + "it must be an absolute path (valid UTF-8)")
        try:
            with open(ice, "rb") as f:
                tomllib.load(f)
        except OSError as e:
            raise ConfigError(bad + f"cannot read it: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(bad + f"not TOML: {e}") from None
    period_ns = period_ns_of(c["rate_hz"])
    if c["spin_margin_us"] > period_ns // 1000:
        raise _OutOfRange("timing.spin-margin-us", c["spin_margin_us"], "0 <= spin-margin-us <= the control period")
    p = c["peer_timeout_ms"]
    if not 1 <= p <= 60_000 or p * 1_000_000 < 2 * period_ns:
        raise _OutOfRange("timing.peer-timeout-ms", p, "two control periods <= peer-timeout-ms <= 60000")
    if not 1 <= c["startup_timeout_ms"] <= 600_000:
        raise _OutOfRange("timing.startup-timeout-ms", c["startup_timeout_ms"], "1 <= startup-timeout-ms <= 600000")
    if c["ticks"] == 0:
        raise _OutOfRange("run.ticks", 0, "run.ticks >= 1")
    if c["rt_policy"] == "fifo" and not 1 <= c["rt_priority"] <= 99:
        raise _OutOfRange("realtime.priority", c["rt_priority"], "1 <= priority <= 99")
    if c["rt_cpu"] is not None and c["rt_cpu"] >= (os.cpu_count() or 1):
        raise _OutOfRange("realtime.cpu", c["rt_cpu"], "0 <= cpu < the number of CPUs")
    if c["rt_prefault_stack_kib"] > 8192:
        raise _OutOfRange("realtime.prefault-stack-kib", c["rt_prefault_stack_kib"], "0 <= prefault-stack-kib <= 8192")


def period_ns_of(rate_hz):
    """Control period in ns, rounded half away from zero (ipc::period_ns)."""
    return int(math.floor(1e9 / rate_hz + 0.5))


# --------------------------------------------------------------------------
# The arm: Eq. (68) (model/src/dynamics.rs, with the controller-notes 1
# inertia corrections), forward kinematics and Jacobian (kinematics.rs), RK4
# with `substeps` per period and the torque held (plant-sim/src/lib.rs).
#
# Every expression keeps nalgebra's order of operations: a matrix-vector
# product is y_i = a_i0 x_0, then y_i = a_ij x_j + y_i for j = 1, 2 (gemv by
# columns); the Cholesky factor and the two triangular solves are those of
# nalgebra 0.35 (`linalg/cholesky.rs`, `linalg/solve.rs`). With the same libm
# (sin, cos) this gives the Rust plant's numbers bit for bit.
# --------------------------------------------------------------------------


class PlantFault(Exception):
    """A fault inside a plant step (the Rust PlantFault)."""


def true_phi(lengths, links):
    """phi = L psi (model/src/params.rs), as a 9 x 10 gemv."""
    l1, l2, _ = lengths

    def second(lk):
        return lk["inertia-com-kgm2"] + lk["mass-kg"] * lk["com-m"] * lk["com-m"]

    k1, k2, k3 = links
    psi = [second(k1), k2["mass-kg"], k2["mass-kg"] * k2["com-m"], second(k2), k3["mass-kg"],
           k3["mass-kg"] * k3["com-m"], second(k3), k1["friction-nms"], k2["friction-nms"], k3["friction-nms"]]
    L = [[0.0] * 10 for _ in range(9)]
    J1, M2, H2, J2, M3, H3, J3, F1, F2, F3 = range(10)
    L[0][J1] = 1.0
    L[0][M2] = l1 * l1
    L[0][J2] = 1.0
    L[0][M3] = l1 * l1 + l2 * l2
    L[0][J3] = 1.0
    L[1][J2] = 1.0
    L[1][M3] = l2 * l2
    L[1][J3] = 1.0
    L[2][J3] = 1.0
    L[3][H2] = l1
    L[3][M3] = l1 * l2
    L[4][H3] = l1
    L[5][H3] = l2
    L[6][F1] = 1.0
    L[7][F2] = 1.0
    L[8][F3] = 1.0
    phi = []
    for i in range(9):
        y = L[i][0] * psi[0]
        for j in range(1, 10):
            y = L[i][j] * psi[j] + y
        phi.append(y)
    return tuple(phi)


class Plant:
    """The simulated arm (plant-sim/src/lib.rs `Plant`)."""

    def __init__(self, lengths, links, substeps, theta0, theta_dot0):
        self.lengths = tuple(lengths)
        self.phi = true_phi(lengths, links)
        self.substeps = substeps
        self.t_s = 0.0
        self.theta = tuple(theta0)
        self.theta_dot = tuple(theta_dot0)

    def acceleration(self, th0, th1, th2, t1, t2, t3, tau0, tau1, tau2):
        """theta_ddot = M^-1 (tau - V_m theta_dot - F_d theta_dot), Eq. (68);
        None if M is not positive definite."""
        sin, cos = math.sin, math.cos
        p1, p2, p3, p4, p5, p6, p7, p8, p9 = self.phi
        # Basis::at
        s2, c2 = sin(th1), cos(th1)
        s3, c3 = sin(th2), cos(th2)
        a23 = th1 + th2
        s23, c23 = sin(a23), cos(a23)
        # M = sum_j phi_j f_j K_j (controller-notes 1: phi3 in m13 and m23);
        # the K_j entries are 0, 1 or 2, the sums in the order j = 1..6.
        q4, q5, q6 = p4 * c2, p5 * c23, p6 * c3
        m11 = p1 + 2.0 * q4 + 2.0 * q5 + 2.0 * q6
        m21 = p2 + q4 + q5 + 2.0 * q6
        m31 = p3 + q5 + q6
        m22 = p2 + 2.0 * q6
        m32 = p3 + q6
        m33 = p3
        # V_m(theta, theta_dot) as printed (Basis::coriolis), phi indices 4..6.
        v11 = -p4 * s2 * t2 - p5 * s23 * t2 - p5 * s23 * t3 - p6 * s3 * t3
        v12 = -(p4 * s2 + p5 * s23) * (t1 + t2) - p5 * s23 * t3 - 2.0 * p6 * s3 * t3
        v13 = -(p5 * s23 + p6 * s3) * (t1 + t3) - p5 * s23 * t2
        v21 = (p4 * s2 + p5 * s23) * t1
        v22 = -p6 * s3 * t3
        v23 = -p6 * s3 * (2.0 * t1 + t2 + t3)
        v31 = (p5 * s23 + p6 * s3) * t1
        v32 = p6 * s3 * (2.0 * t1 + t2)
        # (V_m + F_d) theta_dot, F_d = diag(phi7, phi8, phi9): matrix sum, then gemv.
        a11, a12, a13 = v11 + p7, v12 + 0.0, v13 + 0.0
        a21, a22, a23_ = v21 + 0.0, v22 + p8, v23 + 0.0
        a31, a32, a33 = v31 + 0.0, v32 + 0.0, 0.0 + p9
        n1 = a13 * t3 + (a12 * t2 + a11 * t1)
        n2 = a23_ * t3 + (a22 * t2 + a21 * t1)
        n3 = a33 * t3 + (a32 * t2 + a31 * t1)
        b1, b2, b3 = tau0 - n1, tau1 - n2, tau2 - n3
        # Cholesky (nalgebra Cholesky::new, lower triangle): None unless each pivot > 0.
        if not m11 > 0.0:
            return None
        d1 = math.sqrt(m11)
        l21, l31 = m21 / d1, m31 / d1
        m22 = -l21 * l21 + m22
        m32 = -l21 * l31 + m32
        if not m22 > 0.0:
            return None
        d2 = math.sqrt(m22)
        l32 = m32 / d2
        m33 = -l31 * l31 + m33
        m33 = -l32 * l32 + m33
        if not m33 > 0.0:
            return None
        d3 = math.sqrt(m33)
        # L y = b (solve_lower_triangular), then L^T x = y (ad_solve_lower_triangular).
        y1 = b1 / d1
        b2 = -y1 * l21 + b2
        b3 = -y1 * l31 + b3
        y2 = b2 / d2
        b3 = -y2 * l32 + b3
        y3 = b3 / d3
        x3 = (y3 - 0.0) / d3
        x2 = (y2 - (0.0 + l32 * x3)) / d2
        x1 = (y1 - ((0.0 + l21 * x2) + l31 * x3)) / d1
        return x1, x2, x3

    def state(self):
        """(t_s, theta, theta_dot, x, x_dot): x from forward kinematics, x_dot = J theta_dot (Eq. 4)."""
        th0, th1, th2 = self.theta
        w0, w1, w2 = self.theta_dot
        la, lb, lc = self.lengths
        # absolute_angles
        q0 = 0.0 + th0
        q1 = q0 + th1
        q2 = q1 + th2
        s0, c0 = math.sin(q0), math.cos(q0)
        s1, c1 = math.sin(q1), math.cos(q1)
        s2, c2 = math.sin(q2), math.cos(q2)
        x0 = 0.0 + la * c0 + lb * c1 + lc * c2
        x1 = 0.0 + la * s0 + lb * s1 + lc * s2
        # Jacobian, accumulated from the distal link towards the base.
        j02 = 0.0 + -lc * s2
        j12 = 0.0 + lc * c2
        j01 = j02 + -lb * s1
        j11 = j12 + lb * c1
        j00 = j01 + -la * s0
        j10 = j11 + la * c0
        xd0 = j02 * w2 + (j01 * w1 + j00 * w0)
        xd1 = j12 * w2 + (j11 * w1 + j10 * w0)
        return self.t_s, self.theta, self.theta_dot, (x0, x1), (xd0, xd1)

    def step(self, tau, dt_s):
        """One control period with `tau` held, `substeps` classical RK4 steps."""
        tau0, tau1, tau2 = tau
        if not (math.isfinite(tau0) and math.isfinite(tau1) and math.isfinite(tau2)):
            raise PlantFault("torque command is not finite")
        h = dt_s / float(self.substeps)
        hh = 0.5 * h
        h6 = h / 6.0
        f = self.acceleration
        a0, a1, a2 = self.theta
        b0, b1, b2 = self.theta_dot
        for _ in range(self.substeps):
            k1 = f(a0, a1, a2, b0, b1, b2, tau0, tau1, tau2)
            if k1 is None:
                raise PlantFault("plant inertia matrix is not positive definite")
            p0, p1, p2 = a0 + b0 * hh, a1 + b1 * hh, a2 + b2 * hh
            u0, u1, u2 = b0 + k1[0] * hh, b1 + k1[1] * hh, b2 + k1[2] * hh
            k2 = f(p0, p1, p2, u0, u1, u2, tau0, tau1, tau2)
            if k2 is None:
                raise PlantFault("plant inertia matrix is not positive definite")
            p0, p1, p2 = a0 + u0 * hh, a1 + u1 * hh, a2 + u2 * hh
            v0, v1, v2 = b0 + k2[0] * hh, b1 + k2[1] * hh, b2 + k2[2] * hh
            k3 = f(p0, p1, p2, v0, v1, v2, tau0, tau1, tau2)
            if k3 is None:
                raise PlantFault("plant inertia matrix is not positive definite")
            p0, p1, p2 = a0 + v0 * h, a1 + v1 * h, a2 + v2 * h
            w0, w1, w2 = b0 + k3[0] * h, b1 + k3[1] * h, b2 + k3[2] * h
            k4 = f(p0, p1, p2, w0, w1, w2, tau0, tau1, tau2)
            if k4 is None:
                raise PlantFault("plant inertia matrix is not positive definite")
            # th += (td + (td2 + td3) * 2 + td4) * (h / 6), td likewise with the accelerations.
            a0 = a0 + (b0 + (u0 + v0) * 2.0 + w0) * h6
            a1 = a1 + (b1 + (u1 + v1) * 2.0 + w1) * h6
            a2 = a2 + (b2 + (u2 + v2) * 2.0 + w2) * h6
            b0 = b0 + (k1[0] + (k2[0] + k3[0]) * 2.0 + k4[0]) * h6
            b1 = b1 + (k1[1] + (k2[1] + k3[1]) * 2.0 + k4[1]) * h6
            b2 = b2 + (k1[2] + (k2[2] + k3[2]) * 2.0 + k4[2]) * h6
        if not all(map(math.isfinite, (a0, a1, a2, b0, b1, b2))):
            raise PlantFault("plant state became non-finite (integration diverged)")
        self.theta = (a0, a1, a2)
        self.theta_dot = (b0, b1, b2)
        self.t_s += dt_s
        return self.state()


def safe_torque(cfg, theta_dot):
    """The configured safe torque: zero, or viscous braking -K_d theta_dot."""
    if cfg["safe_torque"] == "zero":
        return (0.0, 0.0, 0.0)
    kd = cfg["braking_kd_nms"]
    return (-(kd[0] * theta_dot[0]), -(kd[1] * theta_dot[1]), -(kd[2] * theta_dot[2]))


def valid_torque(tau):
    return all(math.isfinite(v) and abs(v) <= MAX_COMMAND_TORQUE_NM for v in tau)


# --------------------------------------------------------------------------
# Logging: one line per event, one statistics line per second, to stderr.
# --------------------------------------------------------------------------

_LEVELS = {"error": 0, "warn": 1, "info": 2, "debug": 3}
_log_level = 2


def log(level, msg, **fields):
    if _LEVELS[level] <= _log_level:
        kv = "".join(f" {k}={v}" for k, v in fields.items())
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())
        print(f"{stamp} {level.upper():>5} rtarm_plant: {msg}{kv}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------
# iceoryx2 glue (the Python form of ipc/src/ports.rs).
# --------------------------------------------------------------------------

_shutdown = False


def _on_signal(signum, frame):
    global _shutdown
    _shutdown = True


class SetupError(Exception):
    """iceoryx2 setup failed, or no controller came (exit status 1)."""


class Fault(Exception):
    """The run ended in a fault (exit status 2)."""


def iceoryx2_config(iox2, cfg):
    """The file `[ipc] iceoryx2-config` if given, else iceoryx2's defaults; then
    our root path and prefix, if given. iceoryx2's own search for a config file
    is never used (the Rust side: ipc/src/ports.rs `iceoryx2_config`). The Rust
    side also refuses a file with a key iceoryx2 does not know; here iceoryx2's
    loader decides (it ignores unknown keys), so the daemon, which reads the same
    file, is the one that names a misspelt key."""
    if cfg["iceoryx2_config"] is not None:
        try:
            config = iox2.config.from_file(iox2.FilePath.new(cfg["iceoryx2_config"]))
        except Exception as e:
            raise SetupError(f"plant config: ipc.iceoryx2-config = {_q(cfg['iceoryx2_config'])} is invalid: "
                             f"not an iceoryx2 0.10 config: {e}") from None
    else:
        config = iox2.config.default()
    if cfg["iceoryx2_root"] is not None:
        root = cfg["iceoryx2_root"]
        if not root.endswith("/"):
            root += "/"
        config.global_cfg.root_path = iox2.Path.new(root)
    if cfg["iceoryx2_prefix"] is not None:
        config.global_cfg.prefix = iox2.FileName.new(cfg["iceoryx2_prefix"])
    return config


def restrict_global_segment(prefix):
    """iceoryx2 makes the domain's 16-byte node counter (/dev/shm/<prefix>...
    .global_mgmt) world-writable; rtarm takes group and world write away when
    it owns it (docs/protocol.md, Security)."""
    try:
        names = os.listdir("/dev/shm")
    except OSError:
        return
    for name in names:
        if name.startswith(prefix) and name.endswith(".global_mgmt"):
            path = os.path.join("/dev/shm", name)
            try:
                st = os.stat(path)
                if st.st_uid == os.geteuid() and st.st_mode & 0o022:
                    os.chmod(path, 0o600)
            except OSError:
                pass


_GLOBAL_MGMT_RE = r"^{}[0-9a-f]+_node\.\d+_\d+_\d+\.global_mgmt$"


def cleanup_domain(iox2, config):
    """As rtarm_ipc::cleanup_domain: once no node of the domain is alive, remove
    the dead nodes' resources and the domain's global management segment."""
    try:
        states = iox2.Node.list(iox2.ServiceType.Ipc, config)
    except Exception:
        return False
    alive = 0
    for s in states:
        if isinstance(s, iox2.NodeState.Dead):
            try:
                s[0].try_remove_stale_resources()
            except Exception:
                pass
        else:
            alive += 1
    if alive:
        return False
    prefix = config.global_cfg.prefix.to_string()
    pattern = re.compile(_GLOBAL_MGMT_RE.format(re.escape(prefix)))
    try:
        for name in os.listdir("/dev/shm"):
            if pattern.match(name):
                os.unlink(os.path.join("/dev/shm", name))
    except OSError:
        pass
    return True


class Ports:
    """The plant's four ports: state publisher + state-ready notifier, command
    subscriber (+ command-ready listener with the `event` wake-up)."""

    def __init__(self, iox2, node, inst, wake):
        self.iox2 = iox2
        L = LOCKSTEP_SERVICE

        def pubsub(name, payload):
            return (node.service_builder(iox2.ServiceName.new(name))
                    .publish_subscribe(payload)
                    .subscriber_max_buffer_size(L["subscriber_max_buffer_size"])
                    .history_size(L["history_size"])
                    .enable_safe_overflow(L["safe_overflow"])
                    .max_publishers(L["max_publishers"])
                    .max_subscribers(L["max_subscribers"])
                    .max_nodes(L["max_nodes"])
                    .subscriber_max_borrowed_samples(L["subscriber_max_borrowed_samples"])
                    .open_or_create())

        def event(name):
            return (node.service_builder(iox2.ServiceName.new(name))
                    .event()
                    .max_notifiers(EVENT_SERVICE["max_notifiers"])
                    .max_listeners(EVENT_SERVICE["max_listeners"])
                    .max_nodes(EVENT_SERVICE["max_nodes"])
                    .open_or_create())

        base = f"rtarm/{inst}"
        self.state_service = pubsub(f"{base}/plant/state", JointState)
        self.publisher = (self.state_service.publisher_builder()
                          .backpressure_strategy(iox2.BackpressureStrategy.DiscardData).create())
        self.state_event = event(f"{base}/plant/state-ready")
        self.notifier = self.state_event.notifier_builder().create()
        self.command_service = pubsub(f"{base}/controller/command", TorqueCommand)
        self.subscriber = (self.command_service.subscriber_builder()
                           .buffer_size(L["subscriber_max_buffer_size"]).create())
        # The event service is opened (its settings checked) whatever the wake-up.
        self.command_event = event(f"{base}/controller/command-ready")
        self.listener = self.command_event.listener_builder().create() if wake == "event" else None
        self.wait_overshoot_ns = self._measure_wait_overshoot() if self.listener is not None else 0

    def _measure_wait_overshoot(self):
        """How much later than asked a timed event wait returns when nothing comes.
        iceoryx2 waits with SO_RCVTIMEO, which the kernel rounds up to whole
        jiffies: with HZ = 250 a 20 µs wait returns after 8 ms. A deadline closer
        than this is waited for by polling instead (see `recv_until`)."""
        worst = 0
        for _ in range(2):
            t = time.monotonic_ns()
            self.listener.timed_wait(self.iox2.Duration.from_micros(MIN_EVENT_WAIT_US))
            worst = max(worst, time.monotonic_ns() - t - MIN_EVENT_WAIT_US * 1000)
        return min(worst, 50_000_000)

    def send(self, msg):
        sample = self.publisher.loan_uninit()
        sample = sample.write_payload(msg)
        sample.send()
        self.notifier.notify()

    def try_recv(self):
        """The oldest command, copied out of shared memory, or None."""
        sample = self.subscriber.receive()
        if sample is None:
            return None
        cmd = TorqueCommand()
        ctypes.memmove(ctypes.addressof(cmd), sample.payload_ptr, ctypes.sizeof(TorqueCommand))
        sample.delete()
        return cmd

    def subscribers(self):
        return self.state_service.dynamic_config.number_of_subscribers

    def publishers(self):
        return self.command_service.dynamic_config.number_of_publishers

    def release(self):
        for port in (self.listener, self.subscriber, self.notifier, self.publisher):
            if port is not None:
                port.delete()
        self.listener = self.subscriber = self.notifier = self.publisher = None
        self.state_service = self.state_event = self.command_service = self.command_event = None


TIMEOUT = "timeout"
SIGNAL = "signal"
#: Shortest event wait, µs: iceoryx2 turns the timeout into SO_RCVTIMEO, where
#: a value that truncates to 0 µs means "wait forever" (ipc/src/ports.rs).
MIN_EVENT_WAIT_US = 20
#: Longest single block in an event wait, so a signal is seen promptly, µs.
EVENT_SLICE_US = 10_000
#: Poll interval of an event wait close to its deadline, ns.
POLL_NS = 100_000


def sleep_until_ns(deadline_ns):
    now = time.monotonic_ns()
    if deadline_ns > now:
        time.sleep((deadline_ns - now) / 1e9)


def wait_until_ns(deadline_ns, wake, margin_ns):
    """clock::wait_until_ns: spin, sleep, or sleep then spin."""
    if wake == "event":
        sleep_until_ns(deadline_ns)
        return
    if wake == "sleep-then-spin":
        sleep_until_ns(deadline_ns - margin_ns)
    while time.monotonic_ns() < deadline_ns:
        pass


def recv_until(ports, deadline_ns, expected_ns, wake, margin_ns):
    """Inbox::recv_until: the next command, TIMEOUT at `deadline_ns` (None:
    never), or SIGNAL. `expected_ns` is when it is expected (sleep-then-spin)."""
    iox2 = ports.iox2
    while True:
        m = ports.try_recv()
        if m is not None:
            return m
        now = time.monotonic_ns()
        if deadline_ns is not None and now >= deadline_ns:
            return TIMEOUT
        if _shutdown:
            return SIGNAL
        if wake == "event" and ports.listener is not None:
            # Block on the event while the deadline is further away than a wait
            # can overshoot; closer to it, poll (sleeps of POLL_NS) so the
            # deadline is kept to a fraction of a millisecond.
            if deadline_ns is None:
                slice_us = EVENT_SLICE_US
            else:
                slice_us = (deadline_ns - now - ports.wait_overshoot_ns - POLL_NS) // 1000
            if slice_us >= MIN_EVENT_WAIT_US:
                try:
                    ports.listener.timed_wait(iox2.Duration.from_micros(min(slice_us, EVENT_SLICE_US)))
                except iox2.ListenerWaitError as e:
                    if "Interrupt" not in str(e):
                        raise SetupError(f"iceoryx2: event wait failed: {e}") from None
            else:
                time.sleep(min(POLL_NS, deadline_ns - now) / 1e9)
        elif wake == "sleep-then-spin" and expected_ns is not None and now + margin_ns < expected_ns:
            target = expected_ns - margin_ns
            if deadline_ns is not None:
                target = min(target, deadline_ns)
            sleep_until_ns(target)
        # spin: go round at once


def wait_for_last(ports, limit_ns, is_last):
    """Inbox::wait_for_last: 'last', 'gone' or 'timeout'."""
    end = time.monotonic_ns() + limit_ns
    while True:
        while True:
            m = ports.try_recv()
            if m is None:
                break
            if is_last(m):
                return "last"
        if ports.publishers() == 0:
            return "gone"
        if time.monotonic_ns() >= end:
            return "timeout"
        time.sleep(200e-6)


def new_session():
    """A random nonzero 32-bit session number for this start."""
    while True:
        s = int.from_bytes(os.urandom(4), "little")
        if s:
            return s


def apply_realtime(cfg):
    """Best effort: SCHED_FIFO, mlockall, CPU pinning as asked; one warning per refused step."""
    if cfg["rt_lock_memory"]:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
                log("warn", "realtime: mlockall refused", error=os.strerror(ctypes.get_errno()))
        except OSError as e:
            log("warn", "realtime: mlockall unavailable", error=e)
    if cfg["rt_cpu"] is not None:
        try:
            os.sched_setaffinity(0, {cfg["rt_cpu"]})
        except OSError as e:
            log("warn", "realtime: CPU pinning refused", cpu=cfg["rt_cpu"], error=e.strerror)
    if cfg["rt_policy"] == "fifo":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg["rt_priority"]))
        except OSError as e:
            log("warn", "realtime: SCHED_FIFO refused, running SCHED_OTHER", priority=cfg["rt_priority"],
                error=e.strerror)
    if cfg["rt_prefault_stack_kib"]:
        log("debug", "realtime: prefault-stack-kib has no meaning for a Python process; ignored")


MISBEHAVIOURS = ("no-watchdog", "skip-seq", "ignore-shutdown", "wrong-version", "slow-reply")


def serve(cfg, misbehave=None):
    """The lockstep server (plant-sim/src/server.rs `serve`). Returns the end
    ('completed', 'controller-shutdown', 'signal'); raises SetupError or Fault."""
    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn if _log_level < 3 else iox2.LogLevel.Info)
    config = iceoryx2_config(iox2, cfg)
    try:
        return _serve(iox2, config, cfg, misbehave)
    finally:
        # Best effort: if this was the last node of the domain, leave nothing behind.
        cleanup_domain(iox2, config)


def _serve(iox2, config, cfg, misbehave):
    inst = cfg["instance"]
    my_id = instance_id(inst)
    period_ns = period_ns_of(cfg["rate_hz"])
    period_s = 1.0 / cfg["rate_hz"]
    pacing, wake = cfg["pacing"], cfg["wake"]
    margin_ns = cfg["spin_margin_us"] * 1000
    version = PROTOCOL_VERSION + 1 if misbehave == "wrong-version" else PROTOCOL_VERSION

    try:
        node = (iox2.NodeBuilder.new()
                .name(iox2.NodeName.new("rtarm-plant-py"))
                .config(config)
                .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                .create(iox2.ServiceType.Ipc))
    except Exception as e:
        raise SetupError(f"iceoryx2: cannot create the node: {type(e).__name__}: {e}") from None
    restrict_global_segment(config.global_cfg.prefix.to_string())
    cleaned = node.try_cleanup_dead_nodes()
    if cleaned.cleanups or cleaned.failed_cleanups:
        log("warn", "removed the resources of dead iceoryx2 nodes", cleaned=cleaned.cleanups,
            failed=cleaned.failed_cleanups)
    try:
        ports = Ports(iox2, node, inst, wake)
    except Exception as e:
        raise SetupError(f"iceoryx2: cannot open the services of instance {inst!r}: {type(e).__name__}: {e}") from None
    try:
        return _loop(cfg, ports, my_id, version, period_ns, period_s, pacing, wake, margin_ns, misbehave)
    finally:
        ports.release()
        del ports, node


def _loop(cfg, ports, my_id, version, period_ns, period_s, pacing, wake, margin_ns, misbehave):
    plant = Plant(cfg["link_lengths_m"], cfg["links"], cfg["substeps"], cfg["theta0"], cfg["theta_dot0"])
    apply_realtime(cfg)
    state_service = f"rtarm/{cfg['instance']}/plant/state"
    log("info", "waiting for a controller", instance=cfg["instance"], pacing=pacing, wake=wake,
        rate_hz=cfg["rate_hz"], misbehave=misbehave or "none",
        event_wait_overshoot_ms=round(ports.wait_overshoot_ns / 1e6, 3))
    end_wait = time.monotonic_ns() + cfg["startup_timeout_ms"] * 1_000_000
    # A controller subscribes to the states *and* publishes commands: a monitor that
    # only reads the states must not start the run.
    while ports.subscribers() < 1 or ports.publishers() < 1:
        if _shutdown:
            return "signal"
        if time.monotonic_ns() >= end_wait:
            raise SetupError(f"no controller subscribed to {state_service} within {cfg['startup_timeout_ms']} ms")
        time.sleep(0.001)

    session = new_session()
    msg = JointState()
    msg.session = session

    def publish(seq, status, s):
        t_s, th, td, x, xd = s
        msg.header.protocol_version = version
        msg.header.instance_id = my_id
        msg.header.seq = seq
        msg.t_s = t_s
        msg.status = status
        msg.theta[0], msg.theta[1], msg.theta[2] = th
        msg.theta_dot[0], msg.theta_dot[1], msg.theta_dot[2] = td
        msg.x[0], msg.x[1] = x
        msg.x_dot[0], msg.x_dot[1] = xd
        now = time.monotonic_ns()
        msg.header.stamp_ns = now
        ports.send(msg)
        return now

    state = plant.state()
    seq = 0
    stale = 0
    watchdog_ns = int(cfg["deadline_ms"] * 1e6)
    latch_after = cfg["latch_after_misses"]
    misses = 0
    latched = False
    counters = {"watchdog_misses": 0, "latches": 0, "bad_header": 0, "bad_torque": 0,
                "ignored_while_latched": 0, "ignored_shutdown": 0}
    status = 0
    t0 = time.monotonic_ns()
    published_ns = publish(seq, status, state)
    last_cmd_ns = None
    next_report = t0 + 1_000_000_000
    window_ticks = 0
    skipped_once = False
    ticks = cfg["ticks"]
    startup_ns = cfg["startup_timeout_ms"] * 1_000_000

    # Every way out of the loop names the end, the status bits of the plant's
    # last state, and whether the controller's last command has been seen.
    while True:
        first = seq == 0 and last_cmd_ns is None
        if misbehave == "no-watchdog" and not first:
            deadline = None
        else:
            deadline = published_ns + (startup_ns if first else watchdog_ns)
        expected = None if pacing == "fast" or last_cmd_ns is None else last_cmd_ns + period_ns
        r = recv_until(ports, deadline, expected, wake, margin_ns)
        if r is SIGNAL:
            end, final_status, controller_done = "signal", 0, False
            break
        if r is TIMEOUT:
            if first:
                end = Fault(f"no command for state {seq} within {cfg['startup_timeout_ms']} ms: controller lost")
                final_status, controller_done = COMM_LOST, False
                break
            # Watchdog: no command in time. The safe torque for this period;
            # latch after `latch-after-misses` misses in a row.
            misses += 1
            counters["watchdog_misses"] += 1
            if misses >= latch_after and not latched:
                latched = True
                counters["latches"] += 1
                log("warn", "communication lost: safe torque latched until the controller resets",
                    seq=seq, misses=misses)
            status = SAFE_TORQUE | (COMM_LOST if latched else 0)
            tau = safe_torque(cfg, state[2])
        else:
            cmd = r
            if cmd.header.protocol_version != PROTOCOL_VERSION or cmd.header.instance_id != my_id:
                # Not our controller's: never obeyed.
                counters["bad_header"] += 1
                continue
            if cmd.flags & FLAG_SHUTDOWN:
                if misbehave == "ignore-shutdown":
                    counters["ignored_shutdown"] += 1
                    continue
                end, final_status, controller_done = "controller-shutdown", 0, True
                if cmd.flags & FLAG_FAULT:
                    # The controller's run failed: so does ours (exit 2, as rtarm-plant-sim).
                    end = Fault("the controller stopped after a fault, a hold or a joint-guard trip (see its log)")
                break
            if cmd.state_seq != seq:
                # An answer to an older state (it arrived after we moved on).
                stale += 1
                continue
            last_cmd_ns = time.monotonic_ns()
            mode = cmd.mode
            if mode == MODE_RESET:
                if latched:
                    log("info", "communication-lost latch cleared by the controller", seq=seq)
                latched = False
                misses = 0
                status = 0
                tau = safe_torque(cfg, state[2])
            elif latched:
                # Only an explicit reset clears the latch.
                counters["ignored_while_latched"] += 1
                continue
            elif mode == MODE_CONTROL:
                t = (cmd.tau[0], cmd.tau[1], cmd.tau[2])
                misses = 0
                if valid_torque(t):
                    status = 0
                    tau = t
                else:
                    counters["bad_torque"] += 1
                    status = SAFE_TORQUE
                    tau = safe_torque(cfg, state[2])
            else:
                misses = 0
                status = 0
                tau = safe_torque(cfg, state[2])

        if ticks is not None and seq + 1 >= ticks:
            # The last state has been answered.
            end, final_status, controller_done = "completed", 0, False
            break
        if misbehave == "slow-reply":
            time.sleep(3 * period_s)
        if pacing == "plant":
            wait_until_ns(t0 + (seq + 1) * period_ns, wake, margin_ns)
        try:
            state = plant.step(tau, period_s)
        except PlantFault as e:
            end = Fault(f"integration fault after state {seq}: {e}")
            final_status, controller_done = PLANT_FAULT, False
            break
        seq += 1
        if misbehave == "skip-seq" and seq == 100 and not skipped_once:
            seq, skipped_once = 101, True
        published_ns = publish(seq, status, state)
        window_ticks += 1

        # Once a second, between ticks: one statistics line.
        if published_ns >= next_report:
            log("info", "plant running", ticks=seq, per_s=window_ticks, stale_commands=stale,
                watchdog_misses=counters["watchdog_misses"], latched=latched,
                bad_header=counters["bad_header"], bad_torque=counters["bad_torque"])
            window_ticks = 0
            next_report += 1_000_000_000
            if next_report < published_ns:
                next_report = published_ns + 1_000_000_000

    log("info", "plant watchdog and validation counters", **counters)
    # The plant's last state (the last good one) says that it stops. Before the
    # plant exits the controller must have read it: wait for a command that
    # answers it (a holding controller's safe command) or the controller's last
    # command, or for the controller to leave (docs/protocol.md, Shutdown).
    last_seq = seq + 1
    publish(last_seq, SHUTDOWN | final_status, state)
    if not controller_done:
        peer = wait_for_last(ports, cfg["peer_timeout_ms"] * 1_000_000,
                             lambda c: (c.flags & FLAG_SHUTDOWN) or c.state_seq == last_seq)
        if peer == "timeout":
            log("warn", "the controller neither acknowledged the plant's shutdown nor left",
                timeout_ms=cfg["peer_timeout_ms"])
    if isinstance(end, Fault):
        raise end
    log("info", "plant stopped", end=end, states=seq + 2, stale_commands=stale)
    return end


def main(argv=None):
    global _log_level
    ap = argparse.ArgumentParser(
        prog="rtarm_plant.py",
        description="Simulated 3-joint arm (Eq. 68) serving the rtarm lockstep protocol (Python peer of rtarm-plant-sim)")
    ap.add_argument("--config", required=True, metavar="FILE",
                    help="plant config file (TOML, the rtarm-plant-sim format)")
    ap.add_argument("--ticks", type=int, help="stop after this many states (overrides run.ticks)")
    ap.add_argument("--misbehave", choices=MISBEHAVIOURS,
                    help="break one rule of the contract on purpose (test aid, see README.md)")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="-v info, -vv debug")
    args = ap.parse_args(argv)
    _log_level = 3 if args.verbose >= 2 else 2
    try:
        with open(args.config, "rb") as f:
            text = f.read().decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        print(f"rtarm_plant.py: error: cannot read plant config {args.config}: {e}", file=sys.stderr)
        return 1
    try:
        cfg = parse_config(text, args.config)
        if args.ticks is not None:
            cfg["ticks"] = args.ticks
            if args.ticks < 1:
                raise ConfigError("run.ticks = 0 is out of range: run.ticks >= 1")
    except ConfigError as e:
        print(f"rtarm_plant.py: error: {e}", file=sys.stderr)
        return 1
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    if args.misbehave:
        log("warn", "misbehaving on purpose (test aid)", kind=args.misbehave)
    try:
        serve(cfg, args.misbehave)
    except SetupError as e:
        print(f"rtarm_plant.py: error: {e}", file=sys.stderr)
        return 1
    except Fault as e:
        print(f"rtarm_plant.py: fault: {e}", file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"rtarm_plant.py: error: {e} (pip install -r drivers/python/requirements.txt)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
