"""Forward and inverse kinematics of the 7-DOF arm (SPEC §2), with the paper errors corrected."""
