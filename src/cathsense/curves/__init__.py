"""cathsense.curves"""
