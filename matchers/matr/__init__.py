"""A pure-PyTorch 2D3D-MATR (the teacher), module by module; see docs/protocol.md section 6.

Module and parameter names follow the reference so that its state dicts load with ``strict=True``.
"""
