"""Files: the config schema and loader (`config`), CSV tables (`tables`), measurement files and
their noise estimates (`measurements`, shared by `fitting` and `jaxacc.monitor`), result files
(`report`) and plots (`plots`)."""
