"""Training: the LightningModule, its callbacks, the builders and the content-addressed model cache."""
