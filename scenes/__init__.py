"""Scene files, manifests and their generators; a package so that the generators share the XML
helpers of :mod:`scenes.make_scenes` by import (``python -m scenes.make_<application>``)."""
