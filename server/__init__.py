"""teletherm server: the control runtime, experiments, storage and the web API.

Depends on `drivers` (the hardware boundary); `drivers` never imports this package.
"""

__version__ = "0.1.0"
