"""cathsense.stream"""
