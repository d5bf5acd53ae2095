"""A third-party allocator package for the plugin tests (README, "Plugins")."""
