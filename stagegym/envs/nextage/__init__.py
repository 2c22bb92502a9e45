"""The Kawada Nextage Open dual-arm family: cloth folding on a table."""
