"""The bodies' sizes that set the safety distance ε (no heavy imports: the CLI reads it).

ORCA's pedestrians are discs of radius 0.3 m (``cpjax.sim.orca``); the robot is taken as
a disc of radius 0.2 m (a small wheeled robot: the bicycle's l = 1 m is its wheelbase in
the dynamics, not its footprint). Two discs touch when their centres are 0.5 m apart, so
the safety distance in c(p, Y) = min_j ‖p − Y_j‖ − ε is ε = 0.5 m: the paper's own example
c(x, y) = ‖x − y‖ − 0.5.
"""

PEDESTRIAN_RADIUS = 0.3  # m
ROBOT_RADIUS = 0.2  # m
SAFETY_DISTANCE = PEDESTRIAN_RADIUS + ROBOT_RADIUS  # ε (m)
