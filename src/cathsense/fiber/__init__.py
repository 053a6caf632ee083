"""cathsense.fiber"""
