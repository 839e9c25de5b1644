# Parameters of the densepcr node (docs/node.md#parameters), as `ros2 launch densepcr
# densepcr.launch.py` passes them (`--params-file`). Every name the node declares is valid
# here; a misspelt one stops the node with the list of known names.
/**:
  ros__parameters:
    input: centre              # centre | roi | detections
    levels: [1024, 4096, 16384]
    cloud_frame: object        # object | camera (needs camera_info; depth optional)
    object_size: 0.5           # metres, the longest side assumed without depth
    iceoryx2: true
    lazy: true
