"""Moved to :mod:`boresight.klv.st0903` (issue 42): the KLV standards have a package of their own, so that
``boresight.io`` holds file formats only.  This name keeps working for a release: it *is* that module (one
module object under both names — its attributes, its private helpers, what a test patches)."""

import sys

from boresight.klv import st0903

sys.modules[__name__] = st0903
