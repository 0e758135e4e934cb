"""Damped-least-squares inverse kinematics on MuJoCo's site Jacobian."""

from __future__ import annotations

import mujoco
import numpy as np


class SiteIK:
    """Joint targets that put a site at a position with its z axis along a direction.

    Iterates ``dq = J^T (J J^T + damping^2 I)^-1 e`` on a private ``MjData`` (kinematics
    only, the simulation is untouched), with ``e`` the position error and the axis error
    ``z_site x z_wanted``; rotation about the axis is left free (a round pusher does not
    care), which leaves one redundant degree of freedom for the damping to settle.
    """

    def __init__(self, model: mujoco.MjModel, site: str, joints: list[str],
                 damping: float = 0.05, max_step: float = 0.2) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site = model.site(site).id
        self.qadr = np.array([model.joint(j).qposadr[0] for j in joints])
        self.dadr = np.array([model.joint(j).dofadr[0] for j in joints])
        self.low = model.jnt_range[[model.joint(j).id for j in joints], 0]
        self.high = model.jnt_range[[model.joint(j).id for j in joints], 1]
        self.damping, self.max_step = damping, max_step
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def site_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site position and z axis for arm joint values ``q``."""
        self.data.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return (self.data.site_xpos[self.site].copy(),
                self.data.site_xmat[self.site].reshape(3, 3)[:, 2].copy())

    def solve(self, q: np.ndarray, target: np.ndarray, axis: np.ndarray,
              iterations: int = 30, tol: float = 1e-4) -> tuple[np.ndarray, float]:
        """Joint values near ``q`` reaching ``target``; returns them and the position error."""
        q = np.array(q, dtype=np.float64)
        m, d = self.model, self.data
        for _ in range(iterations):
            d.qpos[self.qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            pos = d.site_xpos[self.site]
            z = d.site_xmat[self.site].reshape(3, 3)[:, 2]
            error = np.concatenate([target - pos, np.cross(z, axis)])
            if np.linalg.norm(error) < tol:
                break
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
            jac = np.vstack([self._jacp[:, self.dadr], self._jacr[:, self.dadr]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self.damping**2 * np.eye(6), error)
            norm = np.linalg.norm(dq)
            if norm > self.max_step:
                dq *= self.max_step / norm
            q = np.clip(q + dq, self.low, self.high)
        pos, _ = self.site_pose(q)
        return q, float(np.linalg.norm(target - pos))
