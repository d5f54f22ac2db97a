"""sovkit.vtsyn"""
