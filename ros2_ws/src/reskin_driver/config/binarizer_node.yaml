binarizer_node: {ros__parameters: {}}
