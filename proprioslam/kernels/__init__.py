"""Compiled inner loops of the estimator (Cython, built when the package is installed).

One file per algorithm module, named after it: ``kernels/stable_pose.pyx`` holds the loops of
``proprioslam/stable_pose.py``. Each kernel is the loop that module documents, over float64
arrays, with the arithmetic in the order the module's numpy reference uses, so the tests can
hold them to it bit for bit. Build in a source tree with ``make kernels``.
"""
