"""Re-express UR's published UR5e link inertias in the body frames of core/sim/assets/ur5e.xml.

UR gives each link's centre of mass c_i and inertia tensor I_i in DH frame i (the frame at the end
of link i). The MJCF body of link i is DH frame i-1 rotated by joint i, so in body coordinates
    pos = (a_i, 0, d_i) + Rx(alpha_i) c_i,   I_body = Rx(alpha_i) I_i Rx(alpha_i)^T.
Run `python -m tools.assets.ur5e_inertia` to print the <inertial> attributes used in the MJCF.
"""

from __future__ import annotations

import numpy as np

from core.robot import UR5E_DH_A, UR5E_DH_ALPHA, UR5E_DH_D

MASSES = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
# UR's DH-frame centres of mass (ur_description physical_parameters.yaml, its "model" values).
COMS = (
    (0, -0.02561, 0.00193),
    (0.2125, 0, 0.11336),
    (0.15, 0, 0.0265),
    (0, -0.0018, 0.01634),
    (0, 0.0018, 0.01634),
    (0, 0, -0.001159),
)
# ixx, ixy, ixz, iyy, iyz, izz about the COM, DH-frame axes (physical_parameters.yaml "tensor").
TENSORS = {
    "shoulder": (0.00700210, 0.00000073, -0.00001053, 0.00648091, 0.00049994, 0.00657286),
    "upper_arm": (0.01505885, -0.00005400, 0.00000563, 0.33388086, -0.00000181, 0.33247207),
    "forearm": (0.00399632, -0.00001365, 0.00137272, 0.07879254, -0.00000660, 0.07848510),
    "wrist_1": (0.00165491, -0.00000282, -0.00000438, 0.00135962, 0.00010157, 0.00126279),
    "wrist_2": (0.00135617, -0.00000274, 0.00000444, 0.00127827, -0.00005048, 0.00096614),
    "wrist_3": (0.00018694, 0.00000006, -0.00000017, 0.00018908, -0.00000092, 0.00025756),
}


def body_inertials() -> list[tuple[str, float, np.ndarray, np.ndarray]]:
    """(link, mass, COM in body frame, 3x3 inertia in body axes) for the six moving links."""
    out = []
    for i, (name, t) in enumerate(TENSORS.items()):
        ixx, ixy, ixz, iyy, iyz, izz = t
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        ca, sa = np.cos(UR5E_DH_ALPHA[i]), np.sin(UR5E_DH_ALPHA[i])
        rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
        pos = np.array([UR5E_DH_A[i], 0.0, UR5E_DH_D[i]]) + rx @ np.array(COMS[i])
        out.append((name, MASSES[i], pos, rx @ inertia @ rx.T))
    return out


def main() -> None:
    for name, mass, pos, inertia in body_inertials():
        full = (inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])
        print(
            f'{name}: mass="{mass}" pos="{" ".join(f"{x:.8g}" for x in pos)}" fullinertia="{" ".join(f"{x:.8g}" for x in full)}"'
        )


if __name__ == "__main__":
    main()
