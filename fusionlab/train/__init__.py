"""Training: the LightningModule, its callbacks and the content-addressed model cache."""
