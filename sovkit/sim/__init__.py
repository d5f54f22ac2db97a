"""sovkit.sim"""
