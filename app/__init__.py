"""The `quadgait` command line: the layer above envs, training and policies (nothing imports it)."""
