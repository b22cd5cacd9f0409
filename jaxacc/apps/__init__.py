"""The applications on top of the library: the `jaxacc` command (`cli`) and the FMU export
(`fmu`, `fmu_slave`). The only layer of jaxacc that imports `fitting`."""
