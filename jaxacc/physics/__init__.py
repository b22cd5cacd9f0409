"""The paper's subsystems (its Figure 3), one module each: the gas and its equations of state
(`gas`, `span2000`), the seal friction (`friction`), the fluid (`fluid`), the orifice
(`orifice`), the piston and its end stops (`piston`), the inputs (`inputs`), the parameter pytree
and its dotted keys (`parameters`), and the vector field that assembles them (`accumulator`).

Nothing here solves, reads a file or imports another layer of jaxacc (but `jaxacc.errors`)."""
