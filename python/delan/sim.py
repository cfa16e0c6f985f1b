"""Rigid-body dynamics from URDF (delan-sim, checked against Pinocchio).

    robot = delan.sim.Robot.by_name("wam7")     # or Robot.from_urdf("arm.urdf")
    tau = robot.rnea(q, qd, qdd)                 # M(q) qdd + c(q, qd) + g(q)
    M = robot.crba(q); qdd = robot.aba(q, qd, tau); g = robot.gravity(q); h = robot.nle(q, qd)

Each method takes one sample as (n,) arrays or a batch as (N, n) arrays.
"""
from ._delan import Robot

__all__ = ["Robot"]
