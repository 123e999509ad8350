"""The robot side: one process per robot (`node`), its controller and the MPC (`mpc`)."""
