policy_node: {ros__parameters: {}}
