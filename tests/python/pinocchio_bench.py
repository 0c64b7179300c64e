"""Pinocchio's side of the model-kernel benchmark (model/benches/chain.rs; docs/model.md,
"Benchmarks").

Usage: pinocchio_bench.py [CALLS]    (default 20000 per kernel; run with the test venv's
                                      interpreter, target/python-venv/bin/python)

Times pin.rnea, pin.crba, pin.computeJointTorqueRegressor (at (q, qd, qdd), and at
(q, 0, qd) without gravity: what rtarm's momentum_regressor computes),
pin.computeCoriolisMatrix and computeJointJacobiansTimeVariation +
getFrameJacobianTimeVariation on the Franka Panda of deploy/robots/panda.urdf
(panda_link0 -> panda_hand, fingers dropped, as rtarm_model reads it), at 1000 random
states (q in [-2, 2], qd in [-3, 3], qdd in [-5, 5]) taken in turn. Every call is timed on
its own with time.perf_counter_ns. The per-call overhead of Python and of the binding is
measured alongside in the same way with trivial calls, and the median of the baseline
(pin.neutral(model) unless --baseline says another) is subtracted from the median and
p99 printed, in microseconds. The baselines:

* `noop`: a Python function of five arguments that returns one of them;
* `pin.neutral(model)`: a binding call that returns an nq-vector;
* `pin.integrate(model, q, v)`: a binding call with two vector arguments (a few flops).
"""
import argparse
import os
import time

import numpy as np
import pinocchio as pin

from pinocchio_reference import path_only

STATES = 1000
OFFSET = np.array([0.01, -0.02, 0.1034])


def panda():
    root = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
    path = os.path.join(root, "deploy", "robots", "panda.urdf")
    with open(path) as f:
        model = pin.buildModelFromXML(path_only(f.read(), "panda_link0", "panda_hand"))
    tip = model.getFrameId("panda_hand")
    tf = model.frames[tip]
    model.addFrame(pin.Frame("task", tf.parentJoint, tip, tf.placement * pin.SE3(np.eye(3), OFFSET), pin.FrameType.OP_FRAME))
    return model, model.getFrameId("task")


def timed(f, states, calls):
    """Sorted per-call wall times (ns) of f(q, v, a) over `calls` calls."""
    ns = np.empty(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(calls):
        q, v, a = states[i % STATES]
        t0 = clock()
        f(q, v, a)
        ns[i] = clock() - t0
    ns.sort()
    return ns


def quantile(ns, p):
    return float(ns[int(round((len(ns) - 1) * p))])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("calls", nargs="?", type=int, default=20000)
    ap.add_argument("--baseline", choices=["noop", "neutral", "integrate"], default="neutral")
    args = ap.parse_args()
    model, task = panda()
    data = model.createData()
    model_ng = pin.Model(model)
    model_ng.gravity = pin.Motion.Zero()
    data_ng = model_ng.createData()
    n = model.nv
    zero = np.zeros(n)
    rng = np.random.default_rng(20261222)
    states = [(rng.uniform(-2.0, 2.0, n), rng.uniform(-3.0, 3.0, n), rng.uniform(-5.0, 5.0, n)) for _ in range(STATES)]

    def noop(m, d, q, v, a):
        return q

    def jdot(q, v, a):
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        return pin.getFrameJacobianTimeVariation(model, data, task, pin.LOCAL_WORLD_ALIGNED)

    baselines = {
        "noop": lambda q, v, a: noop(model, data, q, v, a),
        "neutral": lambda q, v, a: pin.neutral(model),
        "integrate": lambda q, v, a: pin.integrate(model, q, v),
    }
    kernels = [
        ("rnea", lambda q, v, a: pin.rnea(model, data, q, v, a)),
        ("crba", lambda q, v, a: pin.crba(model, data, q)),
        ("computeJointTorqueRegressor(q, qd, qdd)", lambda q, v, a: pin.computeJointTorqueRegressor(model, data, q, v, a)),
        ("computeJointTorqueRegressor(q, 0, qd), g = 0",
         lambda q, v, a: pin.computeJointTorqueRegressor(model_ng, data_ng, q, zero, v)),
        ("computeCoriolisMatrix", lambda q, v, a: pin.computeCoriolisMatrix(model, data, q, v)),
        ("JointJacobiansTimeVariation + getFrame..", jdot),
    ]
    # Warm up everything once, then time the baselines between the kernels too, so a
    # drift of the machine shows.
    for _, f in list(baselines.items()) + kernels:
        timed(f, states, min(args.calls, 2000))
    base = {k: timed(f, states, args.calls) for k, f in baselines.items()}
    overhead = quantile(base[args.baseline], 0.5)
    print(f"Pinocchio {pin.__version__} on the Panda (n = {n}), {args.calls} calls per kernel, "
          f"per call minus the median of the baseline '{args.baseline}' ({overhead / 1e3:.3f} us)")
    print("baselines (raw, not subtracted):")
    for k, ns in base.items():
        print(f"  {k:<44} median {quantile(ns, 0.5) / 1e3:8.3f} us  p99 {quantile(ns, 0.99) / 1e3:8.3f} us")
    print(f"  {'kernel':<44} {'median us':>10} {'p99 us':>10}")
    for name, f in kernels:
        ns = timed(f, states, args.calls)
        print(f"  {name:<44} {(quantile(ns, 0.5) - overhead) / 1e3:10.3f} {(quantile(ns, 0.99) - overhead) / 1e3:10.3f}")
    again = timed(baselines[args.baseline], states, args.calls)
    print(f"baseline '{args.baseline}' again after the kernels: median {quantile(again, 0.5) / 1e3:.3f} us")


if __name__ == "__main__":
    main()
