"""magcath_ros: ament_python package, also pip-installable into a plain venv."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "magcath_ros"

# The ROS 2 Jazzy Python wheels (PyPI) for a venv without a ROS install. On a
# Jazzy install these come from the distribution instead (package.xml).
# The bridges' libraries: OpenIGTLink (3D Slicer, scanners) and Foxglove's live view (PyPI).
BRIDGES = ["pyigtl", "foxglove-sdk"]

ROS_WHEELS = [
    "ros-jazzy-rclpy[fastrtps]",
    "ros-jazzy-rmw-fastrtps-cpp",
    "ros-jazzy-common-interfaces",
    "ros-jazzy-rosgraph-msgs",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["tests", "tests.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/msg_config", glob("msg_config/*.yaml") + glob("msg_config/*.json")),
        (f"share/{PACKAGE}/bags", glob("bags/*.mcap")),
    ],
    python_requires=">=3.10",
    install_requires=["numpy", "scipy", "numba", "pyyaml", "mcap", "matplotlib"],
    extras_require={
        # threadpoolctl: the feedback node holds BLAS to one thread (magcath_ros/nodes/feedback.py says why).
        "ros": [*ROS_WHEELS, "threadpoolctl"],
        "bridges": BRIDGES,
        "test": [
            *ROS_WHEELS,
            "threadpoolctl",
            *BRIDGES,
            "websockets",
            "pytest",
            "pytest-xdist",  # the README's test command runs the suite on every core (-n auto)
            "hypothesis",
            "rosbags",
            "mcap-ros2-support",
            "ruff",
        ],
        # The peer solvers of bench/peers.py, installed into an environment of their own.
        "bench": ["pyelastica", "openseespy"],
    },
    zip_safe=True,
    maintainer="magcath_ros maintainers",
    maintainer_email="maintainers@magcath.invalid",
    description="Model-based control of MRI-actuated steerable catheters (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "magcath = magcath_ros.cli:main",
            "model_node = magcath_ros.nodes.model_node:main",
            "inverse_node = magcath_ros.nodes.inverse_node:main",
            "feedback_node = magcath_ros.nodes.feedback:main",
            "recorder = magcath_ros.nodes.recorder:main",
            "replay = magcath_ros.nodes.replay:main",
            "scanner_sim = magcath_ros.nodes.scanner_sim:main",
            "tracker = magcath_ros.nodes.tracker:main",
            "slice_follower = magcath_ros.nodes.slice_follower:main",
            "supervisor = magcath_ros.nodes.supervisor:main",
            "igtl_bridge = magcath_ros.nodes.igtl_bridge:main",
            "foxglove_bridge = magcath_ros.nodes.foxglove_bridge:main",
        ],
    },
)
