test: v1
