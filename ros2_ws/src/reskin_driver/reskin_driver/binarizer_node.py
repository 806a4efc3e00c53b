"""binarizer_node (placeholder until its issue lands): starts, spins, shuts down cleanly."""
from rclpy.node import Node

from tactile_iht.rosutil import run_node


class Placeholder(Node):
    def __init__(self) -> None:
        super().__init__("binarizer_node")
        self.get_logger().info("binarizer_node started (placeholder)")


def main(args=None) -> int:
    return run_node(Placeholder, args)


if __name__ == "__main__":
    raise SystemExit(main())
