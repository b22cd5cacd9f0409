"""Many simulations: the batch engine (`batch`), Dask clusters (`cluster`), checkpoints and the
output lock (`checkpoint`), sweeps (`sweep`), Monte Carlo (`montecarlo`, `sampling`,
`sensitivity`, `sketch`) and the virtual test rig that makes synthetic measurements (`rig`)."""
