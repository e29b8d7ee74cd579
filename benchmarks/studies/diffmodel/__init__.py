"""diffmodel"""
