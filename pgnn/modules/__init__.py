"""Networks, pure loss functions, the normaliser and the LightningModule that combines them."""
