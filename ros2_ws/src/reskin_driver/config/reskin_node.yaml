reskin_node: {ros__parameters: {}}
