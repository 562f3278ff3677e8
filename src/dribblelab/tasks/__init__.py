"""Task package registered through the mjlab.tasks entry point."""

from dribblelab.tasks import dribble  # noqa: F401
