sim_node: {ros__parameters: {}}
