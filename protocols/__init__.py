"""Protocol cards (TOML), installed as ``i2pbench.protocols`` so they are found outside the repo."""
