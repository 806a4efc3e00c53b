"""allegro_node (placeholder until its issue lands): starts, spins, shuts down cleanly."""
from rclpy.node import Node

from tactile_iht.rosutil import run_node


class Placeholder(Node):
    def __init__(self) -> None:
        super().__init__("allegro_node")
        self.get_logger().info("allegro_node started (placeholder)")


def main(args=None) -> int:
    return run_node(Placeholder, args)


if __name__ == "__main__":
    raise SystemExit(main())
