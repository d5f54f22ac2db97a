"""sovkit.tools"""
