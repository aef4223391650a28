"""Hip- and knee-angle corrections of the MuJoCo muscle paths to the original's, for the ``"osim"`` dynamics.

The MJCF approximates the original's moving path points (rect_fem and vasti insertions, a function of knee angle)
by a fixed point and a wrap, and keeps its conditional points (hamstrings, gastroc, iliopsoas) always on. The differences
``L_original - L_mujoco`` depend on the hip flexion and knee angles of the muscle's leg (hip adduction is held at 0):
they and their derivatives (1e-5 rad central differences) are tabulated over hip flexion -40..130 deg (2.5 deg
steps: at 10 deg, iliopsoas, whose conditional point drops out above 45 deg, was off by up to 0.22 mm, 0.008 Fmax, in
late swing) and knee angle -124..16 deg (2 deg steps) in ``assets/osim_path_corrections.npz``, once with the muscle's
conditional path point on and once with it off (each branch is smooth). The ``"osim"`` dynamics picks the branch by
the point's hip- or knee-angle range, as the original does (its length jumps where the point switches), interpolates
bilinearly, adds the length to the path length and the derivatives to the moment arms about hip and knee. Every
other muscle gets the constant difference at the default pose.

The file also holds the ``"osim"`` model's initial knee couplings (``knee_polycoef``): MuJoCo's quartic polynomials of
the knee translations refitted to the original's splines over the gait's range, -90..10 deg (within 0.21 mm there;
the default model's fit spans -120..10 deg, 0.46 mm). While stepping, ``osim_paths.KneeCoupling`` replaces them by the
splines' own cubic pieces.

Run: ``python -m sb3_d4td3.envs.l2m.tooling.path_corrections``.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from sb3_d4td3.envs.l2m import model as l2m_model
from sb3_d4td3.envs.l2m.tooling import fidelity
from sb3_d4td3.envs.l2m.tooling.osim_geometry import knee_splines, reference_path_length

OUT = l2m_model.OSIM_TABLES
HIP_DEG = (-40.0, 2.5, 69)  # start, step, count
KNEE_DEG = (-124.0, 2.0, 71)  # includes 0 (the default pose) as a grid point
H = 1e-5
KNEE_FIT_DEG = (-90.0, 10.0)
#: muscles whose path differs from the original's (moving or conditional path points)
CORRECTED = ("rect_fem", "vasti", "hamstrings", "gastroc", "iliopsoas")


def _grid(spec: tuple[float, float, int]) -> np.ndarray:
    start, step, n = spec
    return np.deg2rad(start + step * np.arange(n))


def knee_polycoef(params: dict) -> tuple[np.ndarray, np.ndarray]:
    """Coupling names and their polynomial coefficients (lowest order first, no constant), fitted on KNEE_FIT_DEG."""
    q = np.deg2rad(np.linspace(*KNEE_FIT_DEG, 201))
    design = np.stack([q**k for k in range(1, 5)], axis=1)
    names, coefs = [], []
    for side in "rl":
        tx, ty = knee_splines(params, side)
        for axis, spline in (("tx", tx), ("ty", ty)):
            names.append(f"knee_{axis}_{side}_coupling")
            coefs.append(np.r_[0.0, np.linalg.lstsq(design, spline(q) - spline(0.0), rcond=None)[0]])
    return np.array(names), np.array(coefs)


def fit() -> dict[str, np.ndarray]:
    """Arrays: ``names``, ``offset_names``/``offset`` (m), ``active_range`` (rad) and ``active_axis`` (0 hip flexion,
    1 knee angle) of each corrected muscle's conditional point, ``hip_grid``
    and ``knee_grid`` ((start, step, n), deg), and ``table`` (muscle, branch off/on, quantity length/d hip/d knee,
    hip, knee), float32."""
    params = l2m_model.load_params()
    model = l2m_model.load_model("3D", "mujoco")  # the same muscle paths as the "osim" model (which reads this file)
    data = mujoco.MjData(model)
    muscles = {m["name"]: m for m in params["muscles"]}
    fidelity.set_pose(model, data, {}, params)
    names = [f"{b}_{s}" for s in "rl" for b in CORRECTED]
    rest = [n for n in muscles if n not in names]
    offset = [muscles[n]["mtu_length_at_default_pose"] - float(data.ten_length[model.tendon(n).id]) for n in rest]
    hips, knees = _grid(HIP_DEG), _grid(KNEE_DEG)
    table = np.zeros((len(names), 2, 3, len(hips), len(knees)))
    ranges, axes = [], []
    for m, name in enumerate(names):
        hip_joint, knee_joint = f"hip_flexion_{name[-1]}", f"knee_angle_{name[-1]}"
        (cond,) = [p for p in muscles[name]["path"] if "active_when" in p]
        axes.append((hip_joint, knee_joint).index(cond["active_when"]["coordinate"]))
        ranges.append(cond["active_when"]["range"])
        for branch in (0, 1):
            points = [p for p in muscles[name]["path"] if branch or p is not cond]
            muscle = {**muscles[name], "path": [{k: v for k, v in p.items() if k != "active_when"} for p in points]}
            tendon = model.tendon(name).id

            def diff(qh: float, qk: float, muscle: dict = muscle, tendon: int = tendon, js=(hip_joint, knee_joint)) -> float:
                fidelity.set_pose(model, data, {js[0]: qh, js[1]: qk}, params)
                coords, pose = fidelity._all_coords(model, data), fidelity._pose_fn(model, data)
                return reference_path_length(params, muscle, coords, pose) - data.ten_length[tendon]

            for i, qh in enumerate(hips):
                for j, qk in enumerate(knees):
                    table[m, branch, 0, i, j] = diff(qh, qk)
                    table[m, branch, 1, i, j] = (diff(qh + H, qk) - diff(qh - H, qk)) / (2 * H)
                    table[m, branch, 2, i, j] = (diff(qh, qk + H) - diff(qh, qk - H)) / (2 * H)
    return {
        "names": np.array(names),
        "offset_names": np.array(rest),
        "offset": np.array(offset),
        "active_range": np.array(ranges),
        "active_axis": np.array(axes),
        "hip_grid": np.array(HIP_DEG),
        "knee_grid": np.array(KNEE_DEG),
        "table": table.astype(np.float32),
        **dict(zip(("knee_coupling_names", "knee_polycoef"), knee_polycoef(params), strict=True)),
    }


def main() -> None:
    arrays: dict[str, Any] = fit()  # Any: mypy would match the arrays against ``allow_pickle: bool``
    np.savez_compressed(OUT, **arrays)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
