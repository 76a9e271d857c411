"""The products: parameters, the routes from heights to products over any backend, terrain and radiance."""
