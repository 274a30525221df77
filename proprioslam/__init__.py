"""proprioslam: proprioceptive mapping of confined tubes from a snake robot's joint angles."""

__version__ = "0.1.0"
