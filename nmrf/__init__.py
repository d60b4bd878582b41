"""nmrf — reachset-conformant human–robot collision models and impact-force verification.

Package layout (each top-level folder of the repository is one subpackage):

* ``nmrf`` (folder ``nmrf/``): sets and the reachability engine.
* ``nmrf.models`` (folder ``models/``): state-space collision models and the model file.
* ``nmrf.pipeline`` (folder ``pipeline/``): data stages (ingest, identify, checks).
* ``nmrf.cli`` (folder ``cli/``): the ``nmrf`` command line.
"""

__version__ = "0.1.0"
