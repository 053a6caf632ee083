"""cathsense.plot"""
