"""Stewart platforms for part positioning (SPEC §2): geometry families, kinematics, statics,
inverse dynamics, workspace and the design cost."""
