"""i2pbench: reproducible image-to-point-cloud registration benchmarks."""

__version__ = "0.1.0"
