"""Robot models.

mjlab is imported before any module of this package: importing mjlab loads the
``mjlab.tasks`` entry points, which import this package's modules in turn, and
they must not find one of them half-initialised.
"""

import mjlab  # noqa: F401
