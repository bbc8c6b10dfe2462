"""Writers of the model files in ``models/`` (the ADAM URDF, the rack's SDF, the example goal streams).

Each module's ``main`` is what the matching script in ``models/`` runs; ``--check`` tells whether the
committed file is stale. They depend on numpy only (the demonstrations' recorder, which needs the IK, is
:mod:`drake_lfd.systems.demo_recording`).
"""
