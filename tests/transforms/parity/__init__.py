"""Parity references of the delay transforms: their exact outputs on fixed scenarios, recorded once.

:mod:`.scenarios` defines the scenarios and replays them; :mod:`.record` writes what the package
computes on them into ``references/`` (one ``.pt`` per scenario); ``tests/transforms/test_parity.py``
replays every scenario and compares each output key, step by step, bit for bit, with its dtype
and device. A change to how the transforms compute (NumPy on the host, torch on the env's
device, ...) must leave every reference unchanged.
"""

__all__: list[str] = []
