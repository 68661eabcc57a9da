"""P2-Net, the joint description-and-detection baseline (see :mod:`.model`).

Registered as the ``p2-net`` matcher (:mod:`.matcher`) and trainer (:mod:`.task`).
"""
