"""CLI entries of the deployment commands (export, play, video, bench)."""

from __future__ import annotations

from typing import Any


def deploy_commands() -> dict[str, tuple[type, Any]]:
  return {}
