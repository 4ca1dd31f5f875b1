"""Vision: camera model, colour detectors and the vision mapper (``cspace/vision``)."""
