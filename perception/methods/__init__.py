"""The generative methods: their base types, the registry, each method and its flow pieces."""
