"""Command-line tools: simulate, replay, record, train, evaluate, select-features, demo."""
