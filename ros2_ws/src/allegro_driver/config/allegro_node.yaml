allegro_node: {ros__parameters: {}}
