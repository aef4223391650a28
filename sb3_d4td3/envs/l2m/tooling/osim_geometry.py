"""OpenSim-side geometry of gait14dof22musc, in MuJoCo frames: splines, the merged foot, reference muscle paths.

Used at build time (knee polynomial fit, site placement) and by the fidelity tests and reports, which measure the
original muscle paths (conditional and moving points included) on the MuJoCo kinematics of the same pose.
"""

from __future__ import annotations

import numpy as np

from sb3_d4td3.envs.l2m.splines import SimmSpline


def os2mj(v) -> np.ndarray:
    """Map an OpenSim vector (x fwd, y up, z right) to MuJoCo (x fwd, y left, z up): (x, -z, y)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[0], -v[2], v[1]])


def os_inertia2mj(diag) -> np.ndarray:
    """Principal inertias (Ixx, Iyy, Izz) in OpenSim axes to MuJoCo axes: (Ixx, Izz, Iyy)."""
    return np.array([diag[0], diag[2], diag[1]], dtype=float)


def knee_splines(params: dict, side: str = "r") -> tuple[SimmSpline, SimmSpline]:
    """The knee's tibia translation splines tx(q), ty(q) (OpenSim femur frame, q = knee angle in rad)."""
    st = {t["axis_name"]: t["function"] for t in params["joints"][f"knee_{side}"]["spatial_transform"]}
    return SimmSpline(st["translation1"]["x"], st["translation1"]["y"]), SimmSpline(
        st["translation2"]["x"], st["translation2"]["y"]
    )


def foot_offsets(params: dict, side: str) -> dict[str, np.ndarray]:
    """Origins of talus, calcaneus and toes in the merged foot frame (= talus frame), OpenSim axes."""
    calcn = np.asarray(params["joints"][f"subtalar_{side}"]["location_in_parent"], dtype=float)
    toes = calcn + np.asarray(params["joints"][f"mtp_{side}"]["location_in_parent"], dtype=float)
    return {f"talus_{side}": np.zeros(3), f"calcn_{side}": calcn, f"toes_{side}": toes}


def merged_foot(params: dict, side: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, COM and full 3x3 inertia (about the COM, OpenSim axes) of talus + calcaneus + toes."""
    offs = foot_offsets(params, side)
    masses, coms, inertias = [], [], []
    for name, off in offs.items():
        b = params["bodies"][name]
        masses.append(b["mass"])
        coms.append(off + np.asarray(b["com"], dtype=float))
        ixx, iyy, izz, ixy, ixz, iyz = b["inertia"]
        inertias.append(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
    m = float(sum(masses))
    com = sum(mi * ci for mi, ci in zip(masses, coms, strict=True)) / m
    inertia = np.zeros((3, 3))
    for mi, ci, ii in zip(masses, coms, inertias, strict=True):
        r = ci - com
        inertia += ii + mi * (np.dot(r, r) * np.eye(3) - np.outer(r, r))  # parallel axis theorem
    return m, com, inertia


def mj_body_of(osim_body: str) -> str:
    """MuJoCo body carrying an OpenSim body (talus, calcn and toes all live in ``foot_<side>``)."""
    for part in ("talus", "calcn", "toes"):
        if osim_body.startswith(part):
            return "foot" + osim_body[len(part) :]
    return osim_body


def point_in_mj_body(params: dict, body: str, location) -> np.ndarray:
    """A point given in an OpenSim body frame, expressed in its MuJoCo body's frame."""
    loc = np.asarray(location, dtype=float)
    side = body[-1]
    if mj_body_of(body) != body:
        loc = loc + foot_offsets(params, side)[body]
    return os2mj(loc)


def path_point_location(params: dict, point: dict, coords: dict[str, float]) -> np.ndarray | None:
    """OpenSim location of a path point at coordinates ``coords``; None if a conditional point is inactive."""
    if "active_when" in point:
        lo, hi = point["active_when"]["range"]
        if not lo <= coords[point["active_when"]["coordinate"]] <= hi:
            return None
    loc = np.asarray(point["location"], dtype=float).copy()
    for k, ax in enumerate("xyz"):
        f = point.get("moving", {}).get(ax)
        if f is not None:
            loc[k] = float(SimmSpline(f["x"], f["y"])(coords[f["coordinate"]]))
    return loc


def reference_path_length(params: dict, muscle: dict, coords: dict[str, float], body_pose) -> float:
    """Muscle-tendon length of the original path (active points only) with body poses from MuJoCo.

    :param body_pose: callable ``name -> (xpos (3,), xmat (3, 3))`` of a MuJoCo body in the world frame
    """
    pts = []
    for p in muscle["path"]:
        loc = path_point_location(params, p, coords)
        if loc is None:
            continue
        pos, mat = body_pose(mj_body_of(p["body"]))
        pts.append(pos + mat @ point_in_mj_body(params, p["body"], loc))
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(pts), axis=0), axis=1)))
