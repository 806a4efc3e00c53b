viewer_node: {ros__parameters: {}}
