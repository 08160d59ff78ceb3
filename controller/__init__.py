"""The central-computer program of Dong et al. 2014: a CANopen master that runs the arm."""
