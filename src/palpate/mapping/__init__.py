"""What was touched, kept: a surface map from the joint readings (issue 24).

:mod:`~palpate.mapping.samples` turns a run's contact samples into points, normals and
forces with covariances; :mod:`~palpate.mapping.gpis` fits a Gaussian-process implicit
surface to them; :mod:`~palpate.mapping.mesh` meshes it; :mod:`~palpate.mapping.evaluate`
compares it with the true surface; :mod:`~palpate.mapping.pipeline` writes the files.
Method and measurements: docs/mapping.md.
"""

from palpate.mapping.samples import ContactMap, MapOptions, build_map

__all__ = ["ContactMap", "MapOptions", "build_map"]
