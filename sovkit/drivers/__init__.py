"""sovkit.drivers"""
