"""sovkit.alignment"""
