"""The physical world behind the devices: joints, independent kinematics, docking contact."""
