"""The rclpy nodes. Run as an executable, SIGINT / SIGTERM request a shutdown (see _shutdown)."""

from ._shutdown import install_early as _install_early

_install_early()
