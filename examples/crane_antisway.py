"""Anti-sway control of the crane from estimated states.

The crane (a trolley on a rail with a double pendulum hanging from it, pushed by a
horizontal force ``u``) is to move its trolley 1 m and leave the load at rest.
The controller is a discrete-time LQR, ``u_k = -K (x_hat_k - x_ref)``, designed on
the crane FMU's own linearization about the hanging equilibrium::

    x_{k+1} - x_eq ~ F (x_k - x_eq) + G u_k,   F = d f / d x,  G = d f / d u

(``F`` from the model's propagation Jacobian, ``G`` by central differences of the
same discrete map), with ``K = (R + G^T P G)^-1 G^T P F`` and ``P`` the solution of
the discrete algebraic Riccati equation (e.g. Anderson & Moore, Optimal Control:
Linear Quadratic Methods, 1990). ``x_ref`` is the equilibrium shifted to
``s = 1 m``. The controller sees only ``x_hat``, the EKF estimate that
:class:`fmukf.Estimator` computes from noisy measurements of ``s`` and ``phi``;
the "real" crane is a second instance of the same FMU. The real crane starts at
rest, hanging straight down; the filter starts from the FMU's start values (rod 1
deflected by 10 degrees, rod 2 by a further 10), a wrong guess it must correct while
the controller already acts on it.

For comparison the same move is made without anti-sway control: a stiff position
servo on the trolley alone (an LQR on ``s`` and ``v`` only, blind to the load),
as a crane driven to its target without regard for the load. It leaves the load
swinging, since the joints are undamped. The sway measure is the load's
horizontal offset from the trolley.

Run ``python examples/crane_antisway.py [--out DIR]``; the plot goes to
``DIR/crane_antisway.png`` (default ``./out/``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import scipy.linalg

from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.models import load_fmu_model
from fmukf.spec import FilterSpec

SAMPLE_TIME = 0.02
"""Controller and filter period [s]."""
DURATION = 15.0
"""Simulated time [s]; the sway is judged after ``SETTLE_TIME``."""
SETTLE_TIME = 10.0
TARGET = 1.0
"""Trolley set point [m]."""
NOISE_SD = {"s": 0.005, "phi": 0.005}
"""Measurement noise [m], [rad]."""
ANTI_SWAY_WEIGHTS = {"prismatic.s": 10.0, "prismatic.v": 1.0, "rev.phi": 50.0, "rev.w": 1.0,
                     "revolute2.phi": 50.0, "revolute2.w": 1.0}
"""State weights of the anti-sway LQR (diagonal of its Q)."""
SERVO_WEIGHTS = {"prismatic.s": 1000.0, "prismatic.v": 1.0}
"""State weights of the trolley-only position servo."""
FORCE_WEIGHT = 1e-3
"""Weight of u^2 [1/N^2] in both designs."""


def hanging_equilibrium(model) -> np.ndarray:
    """State with the trolley at 0 and both links hanging straight down at rest.

    The crane's upper joint angle ``rev.phi`` is measured from the rail (the output
    ``phi = rev.phi + pi/2`` from the vertical), the lower one relative to the upper.
    """
    x = np.zeros(model.nx)
    x[model.state_names.index("rev.phi")] = -np.pi / 2
    return x


def linearize(model, x_eq: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F, G)`` of the discrete map over one sample at ``x_eq``, ``u = 0``."""
    x1, F = model.propagate_jacobian(x_eq, np.zeros(model.nu), 0.0, dt)
    if not np.allclose(x1, x_eq, atol=1e-9):
        raise RuntimeError(f"the state {x_eq} is not an equilibrium of the crane: it moves to {x1}")
    du = 1e-3
    G = (model.propagate(x_eq, [du], 0.0, dt) - model.propagate(x_eq, [-du], 0.0, dt)) / (2 * du)
    return F, G[:, None]


def lqr(F: np.ndarray, G: np.ndarray, Qc: np.ndarray, Rc: np.ndarray) -> np.ndarray:
    """Discrete LQR gain ``K = (R + G^T P G)^-1 G^T P F``."""
    P = scipy.linalg.solve_discrete_are(F, G, Qc, Rc)
    return np.linalg.solve(Rc + G.T @ P @ G, G.T @ P @ F)


def load_offset(x: np.ndarray, names, lengths: tuple[float, float]) -> float:
    """Horizontal offset of the load from the trolley [m]."""
    a1 = x[names.index("rev.phi")]
    a2 = a1 + x[names.index("revolute2.phi")]
    return lengths[0] * np.cos(a1) + lengths[1] * np.cos(a2)


def closed_loop(fmu: Path, spec: FilterSpec, gain: np.ndarray, x_ref: np.ndarray,
                feedback: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Simulate the plant FMU under ``u = -gain (x_hat - x_ref)`` over the states ``feedback``."""
    plant = load_fmu_model(fmu, integrator="rk4", step=SAMPLE_TIME / 10,
                           parameters=dict(spec.parameters))
    estimator = Estimator.from_spec(spec)
    rng = np.random.default_rng(seed)
    n = int(round(DURATION / SAMPLE_TIME)) + 1
    times = np.arange(n) * SAMPLE_TIME
    x = hanging_equilibrium(plant)
    sd = np.array([NOISE_SD[name] for name in plant.output_names])
    X, Xhat, U, Y = (np.empty((n, plant.nx)), np.empty((n, plant.nx)), np.empty(n),
                     np.empty((n, plant.ny)))
    u = 0.0
    for k, t in enumerate(times):
        y = plant.output(x, [u], t) + sd * rng.standard_normal(plant.ny)
        x_hat = estimator.step(t, y=dict(zip(plant.output_names, y)),
                               u=[u] if k == 0 else None).mean
        u = float(-(gain @ (x_hat - x_ref)[feedback])[0])
        estimator.set_input([u])
        X[k], Xhat[k], U[k], Y[k] = x, x_hat, u, y
        if k + 1 < n:
            x = plant.propagate(x, [u], t, times[k + 1])
    return {"time": times, "x": X, "x_hat": Xhat, "u": U, "y": Y}


def main(out_dir: str | Path = "out", seed: int = 1) -> dict[str, float | str]:
    """Run both moves, write ``crane_antisway.png`` into ``out_dir``, return the figures.

    ``final_position[_error]`` of the trolley [m], ``sway_amplitude`` (largest load offset
    after ``SETTLE_TIME``) with and without anti-sway control and their ``sway_ratio``,
    the worst state's ``estimation_rmse_after_settling``, ``max_force`` [N], ``plot``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = double_pendulum()
    spec = FilterSpec.from_fmu(fmu, algorithm="ekf", sample_time=SAMPLE_TIME)
    spec = spec.with_outputs(**{name: {"R": sd ** 2} for name, sd in NOISE_SD.items()})
    lengths = _link_lengths(spec)

    model = load_fmu_model(fmu, integrator="rk4", step=SAMPLE_TIME / 10,
                           parameters=dict(spec.parameters))
    names = model.state_names
    x_eq = hanging_equilibrium(model)
    F, G = linearize(model, x_eq, SAMPLE_TIME)
    x_ref = x_eq.copy()
    x_ref[names.index("prismatic.s")] = TARGET

    Rc = np.array([[FORCE_WEIGHT]])
    full = np.arange(len(names))
    K = lqr(F, G, np.diag([ANTI_SWAY_WEIGHTS[n] for n in names]), Rc)
    trolley = np.array([names.index("prismatic.s"), names.index("prismatic.v")])
    K_trolley = lqr(F[np.ix_(trolley, trolley)], G[trolley],
                    np.diag([SERVO_WEIGHTS[names[i]] for i in trolley]), Rc)

    anti = closed_loop(fmu, spec, K, x_ref, full, seed)
    plain = closed_loop(fmu, spec, K_trolley, x_ref, trolley, seed)

    def sway(run):
        return np.array([load_offset(x, names, lengths) for x in run["x"]])

    t = anti["time"]
    late = t >= SETTLE_TIME
    sway_anti, sway_plain = sway(anti), sway(plain)
    s_idx = names.index("prismatic.s")
    metrics = {
        "final_position": float(anti["x"][-1, s_idx]),
        "final_position_error": float(abs(anti["x"][-1, s_idx] - TARGET)),
        "sway_amplitude": float(np.max(np.abs(sway_anti[late]))),
        "sway_amplitude_uncontrolled": float(np.max(np.abs(sway_plain[late]))),
        "uncontrolled_final_position": float(plain["x"][-1, s_idx]),
        "estimation_rmse_after_settling": float(np.sqrt(np.mean(
            (anti["x_hat"][late] - anti["x"][late]) ** 2, axis=0)).max()),
        "max_force": float(np.max(np.abs(anti["u"]))),
    }
    metrics["sway_ratio"] = metrics["sway_amplitude"] / metrics["sway_amplitude_uncontrolled"]
    metrics["plot"] = str(_plot(out_dir / "crane_antisway.png", t, anti, plain, sway_anti,
                                sway_plain, s_idx))
    return metrics


def _link_lengths(spec: FilterSpec) -> tuple[float, float]:
    """The crane's two rods are each half of its ``length`` parameter."""
    half = 0.5 * float(spec.parameters["length"])
    return half, half


def _plot(path: Path, t, anti, plain, sway_anti, sway_plain, s_idx) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax = axes[0]
    ax.plot(t, plain["x"][:, s_idx], color="0.6", label="trolley servo, no anti-sway")
    ax.plot(t, anti["x"][:, s_idx], color="C0", label="anti-sway LQR (true)")
    ax.plot(t, anti["x_hat"][:, s_idx], "--", color="C1", lw=1, label="anti-sway LQR (estimated)")
    ax.axhline(TARGET, color="k", lw=0.5)
    ax.set_ylabel("trolley position s [m]")
    ax.legend(loc="lower right")
    ax = axes[1]
    ax.plot(t, sway_plain, color="0.6", label="trolley servo, no anti-sway")
    ax.plot(t, sway_anti, color="C0", label="anti-sway LQR")
    ax.axvline(SETTLE_TIME, color="k", lw=0.5, ls=":")
    ax.set_ylabel("load offset from trolley [m]")
    ax.legend(loc="upper right")
    ax = axes[2]
    ax.plot(t, plain["u"], color="0.6", label="trolley servo, no anti-sway")
    ax.plot(t, anti["u"], color="C0", label="anti-sway LQR")
    ax.set_ylabel("force u [N]")
    ax.set_xlabel("time [s]")
    fig.suptitle("Crane: 1 m move from estimated states (EKF on measured s, phi)")
    fig.tight_layout()
    from fmukf.io import atomic_open

    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="out", help="folder for the plot (default: ./out)")
    parser.add_argument("--seed", type=int, default=1, help="measurement-noise seed")
    args = parser.parse_args()
    figures = main(args.out, args.seed)
    width = max(map(len, figures))
    for key, value in figures.items():
        print(f"{key:<{width}}  {value:.4g}" if isinstance(value, float) else
              f"{key:<{width}}  {value}")
