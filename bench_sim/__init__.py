"""bench_sim: EPS plant models, parameter sets, and the simulated EPS ECU on CAN."""
