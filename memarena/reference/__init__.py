"""The reference memory reader: latents, collection, training, probing, the comparison."""
