"""sovkit.acquisition"""
