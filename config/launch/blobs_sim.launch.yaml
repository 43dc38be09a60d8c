# Simulated camera looking at the MARCO 4-blob target; the blob detector publishes ordered features.
#   ros2 launch vs_common blobs_sim.launch.yaml      (or: vs launch config/launch/blobs_sim.launch.yaml)
launch:
  - group:
      children:
        - push-ros-namespace: {namespace: marco}
        - set_parameters_from_file: {filename: $(dirname)/../blobs_sim.yaml}
        - node: {pkg: vs_sim, exec: sim, name: sim, output: screen, on_exit: shutdown}
        - node: {pkg: vs_perception, exec: blob_detector, name: blob_detector, output: screen, on_exit: shutdown}
