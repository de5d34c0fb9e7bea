"""The framework: plugin specs and registry, config, runner, caches, results, metrics and the CLI."""
