"""Matcher plug-ins for i2pbench, installed as ``i2pbench_matchers``.

Matchers import :mod:`i2pbench`; :mod:`i2pbench` never imports them (they are found through the
``i2pbench.matchers`` entry-point group).
"""
