name: ours
