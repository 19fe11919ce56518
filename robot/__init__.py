"""The simulated Franka Research 3: model, kinematics, Cartesian velocity interface, plant, reflex.

MuJoCo is the world (`plant`); everything that would run on a real robot (`kinematics`,
`interface`, `safety`) uses pinocchio only.

May import: controller/ only (the parameter idiom, the control period, the root exception).
Never app/.
"""
