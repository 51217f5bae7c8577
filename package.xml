<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>magcath_ros</name>
  <version>0.1.0</version>
  <description>Model-based control of MRI-actuated steerable catheters: quasi-static 3D deflection model, inverse, nodes, MCAP recording and replay.</description>
  <maintainer email="maintainers@magcath.invalid">magcath_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The MCAP writer and reader use the `mcap` Python package (PyPI), which
       has no rosdep key: on a Jazzy install, `pip install mcap` beside it.
       The compiled model kernels use `numba` (PyPI, with llvmlite; scipy
       above serves its linear algebra). Its rosdep key python3-numba maps to
       Debian's package only (on Ubuntu only bionic and focal), not to Jazzy's
       Ubuntu 24.04: there, `pip install numba` beside it.
       The bridges (magcath igtl, magcath foxglove) use `pyigtl` and
       `foxglove-sdk` (PyPI, the `bridges` extra of setup.py), which have no
       rosdep keys: `pip install pyigtl foxglove-sdk` beside a Jazzy install.
       The feedback node holds BLAS to one thread with `threadpoolctl` (PyPI;
       Ubuntu has python3-threadpoolctl, but no rosdep key for it was verified
       here): `pip install threadpoolctl` (or apt) beside a Jazzy install. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- The tests also read MCAP files with the `rosbags` and `mcap-ros2-support`
       Python packages, and watch the Foxglove bridge with `websockets` (PyPI, no
       rosdep keys): pip install them for colcon test. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
