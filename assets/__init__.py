"""Lab, crate and avatar models, their textures, licences and the script that builds them."""
