"""The ParkingTransformer (see parking_transformer.py for the data flow)."""
from parkpilot.learning.model.config import (AdapterConfig, BackboneConfig, DecoderConfig, LanguageConfig,
                                             MemoryConfig, ModelConfig, PositionEncodingConfig)
from parkpilot.learning.model.language import train_tokenizer
from parkpilot.learning.model.memory import Memory
from parkpilot.learning.model.parking_transformer import ParkingTransformer

__all__ = ["AdapterConfig", "BackboneConfig", "DecoderConfig", "LanguageConfig", "MemoryConfig", "ModelConfig",
           "PositionEncodingConfig", "ParkingTransformer", "Memory", "train_tokenizer"]
