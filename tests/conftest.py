import jax

# float64 throughout the tests (sgdisc enables it on import too).
jax.config.update("jax_enable_x64", True)
