"""cathsense.contact"""
