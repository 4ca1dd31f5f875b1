"""The simulator: worlds (:mod:`.world`, :mod:`.scene`), exact geometry kernels
(:mod:`.raycast`), the differential-drive robot (:mod:`.robot`), simulated sensors
(:mod:`.sensors`) and their assembly (:mod:`.simulation`). Import the submodules directly;
this package imports nothing so that light commands stay light.
"""
