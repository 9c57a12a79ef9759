"""Moved to :mod:`boresight.klv.misp_time` (issue 42): the KLV standards have a package of their own, so that
``boresight.io`` holds file formats only.  This name keeps working for a release: it *is* that module (one
module object under both names — its attributes, its private helpers, what a test patches)."""

import sys

from boresight.klv import misp_time

sys.modules[__name__] = misp_time
