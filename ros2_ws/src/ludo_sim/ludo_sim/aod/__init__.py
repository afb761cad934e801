"""Single-target active object detection (AOD) environment over cached per-view tables.

``tables`` (the data contract with perception), ``reward`` (paper eq. 3), ``core`` (the one
stepping implementation), ``gym_env`` (Gymnasium face) and ``vector_env`` (batched face).
"""
