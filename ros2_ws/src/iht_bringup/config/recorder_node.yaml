recorder_node: {ros__parameters: {}}
