"""The release's path of the dataset registry: every name of :mod:`prismatic.vla.datasets.oxe`, re-exported."""

from prismatic.vla.datasets.oxe import *  # noqa: F401,F403
from prismatic.vla.datasets.oxe import __all__  # noqa: F401
