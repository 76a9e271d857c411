"""SH algebra: the real SH basis, batched products and exponentiation."""
