"""The browser viewer of a dive's products: the page, its bundled scripts, and the files it reads."""
